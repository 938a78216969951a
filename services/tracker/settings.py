from pydantic_settings import BaseSettings, SettingsConfigDict


class TrackerSettings(BaseSettings):
    """Settings of the tracker service, from ``TRACKER_*`` environment variables."""

    model_config = SettingsConfigDict(env_prefix="TRACKER_", frozen=True)

    log_level: str = "INFO"

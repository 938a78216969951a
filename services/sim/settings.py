from pydantic_settings import BaseSettings, SettingsConfigDict


class SimSettings(BaseSettings):
    """Settings of the sim service, from ``SIM_*`` environment variables."""

    model_config = SettingsConfigDict(env_prefix="SIM_", frozen=True)

    log_level: str = "INFO"

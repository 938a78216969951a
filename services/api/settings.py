from pydantic_settings import BaseSettings, SettingsConfigDict


class ApiSettings(BaseSettings):
    """Settings of the api service, from ``API_*`` environment variables."""

    model_config = SettingsConfigDict(env_prefix="API_", frozen=True)

    log_level: str = "INFO"

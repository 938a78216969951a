from pydantic_settings import BaseSettings, SettingsConfigDict


class StructureSettings(BaseSettings):
    """Settings of the structure service, from ``STRUCTURE_*`` environment variables."""

    model_config = SettingsConfigDict(env_prefix="STRUCTURE_", frozen=True)

    log_level: str = "INFO"

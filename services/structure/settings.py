from pathlib import Path

from pydantic import Field, field_validator
from pydantic_settings import BaseSettings, SettingsConfigDict

from shared import topics


class StructureSettings(BaseSettings):
    """Settings of the structure service, from ``STRUCTURE_*`` environment variables."""

    model_config = SettingsConfigDict(env_prefix="STRUCTURE_", frozen=True)

    log_level: str = "INFO"
    mechanism: str = ""  # the mechanism learned, its keys obik/<mechanism>/...; "": the default one (obik/...)
    model_dir: Path = Path(".obik/model")  # the last good model, served again after a restart
    max_versions: int = Field(default=20, ge=1)  # learned versions kept in model_dir, the current one besides
    clustering: str = "quasi-clique"
    gamma: float = 0.7

    @field_validator("mechanism")
    @classmethod
    def _a_mechanism(cls, name: str) -> str:
        topics.mechanism_keys(name)  # InvalidName, a ValueError, names the problem
        return name

    @property
    def keys(self) -> topics.Keys:
        return topics.mechanism_keys(self.mechanism)

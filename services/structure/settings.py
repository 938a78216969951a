from pathlib import Path

from pydantic import Field
from pydantic_settings import SettingsConfigDict

from shared.service import MechanismSettings


class StructureSettings(MechanismSettings):
    """Settings of the structure service, from ``STRUCTURE_*`` environment variables."""

    model_config = SettingsConfigDict(env_prefix="STRUCTURE_", frozen=True)

    log_level: str = "INFO"
    model_dir: Path = Path(".obik/model")  # the last good model, served again after a restart
    max_versions: int = Field(default=20, ge=1)  # learned versions kept in model_dir, the current one besides
    clustering: str = "quasi-clique"
    gamma: float = 0.7

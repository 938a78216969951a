from pathlib import Path

from pydantic import field_validator
from pydantic_settings import SettingsConfigDict

from shared.service import MechanismSettings


class TrackerSettings(MechanismSettings):
    """Settings of the tracker service, from ``TRACKER_*`` environment variables."""

    model_config = SettingsConfigDict(env_prefix="TRACKER_", frozen=True)

    log_level: str = "INFO"
    backend: str = "klt"  # klt | oracle | cotracker3
    checkpoint: Path | None = None  # the cotracker3 backend's weights, a local file (never downloaded)
    points_per_camera: int = 600
    work_dir: Path = Path(".obik/tracker")  # each run's frames are recorded here as a dataset
    idle_timeout_s: float = 15.0  # a run whose last frame never arrives ends this long after its last frame

    @field_validator("checkpoint", mode="before")
    @classmethod
    def _unset_when_empty(cls, value: object) -> object:
        return None if value == "" else value

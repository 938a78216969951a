from pathlib import Path

from pydantic_settings import BaseSettings, SettingsConfigDict


class SimSettings(BaseSettings):
    """Settings of the sim service, from ``SIM_*`` environment variables."""

    model_config = SettingsConfigDict(env_prefix="SIM_", frozen=True)

    log_level: str = "INFO"
    mjcf: Path | None = None  # default: the built-in UR5-class arm
    rig: Path | None = None
    width: int = 640
    height: int = 480
    depth_noise: str = "default"
    dataset_root: Path = Path(".obik/datasets")  # LearnRequest.dataset is read from under here, nowhere else
    fps: float = 30.0  # stamps of published frames; rendering runs as fast as it can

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
    fps: float = 30.0  # learning runs: stamps of published frames (rendering runs as fast as it can); live: the rate
    live: bool = False  # render the mechanism continuously on obik/sim/live, moved by obik/sim/command
    live_trajectory: str = ""  # what moves it until the first command ("": it stands at home), e.g. "multisine"
    live_frames: int = 300  # the trajectory's length (frames at SIM_FPS), played back and forth
    live_speed_rad_s: float = 1.0  # kinematic joints move toward their targets at up to these speeds
    live_speed_m_s: float = 0.25

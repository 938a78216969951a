from pathlib import Path
from typing import Any

from pydantic import Field
from pydantic_settings import SettingsConfigDict

from services.sim.simulator import SimConfig
from shared.service import MechanismSettings


class SimSettings(MechanismSettings):
    """Settings of the sim service, from ``SIM_*`` environment variables."""

    model_config = SettingsConfigDict(env_prefix="SIM_", frozen=True)

    log_level: str = "INFO"
    mjcf: Path | None = None  # default: the built-in UR5-class arm
    rig: Path | None = None
    mjcf_cameras: bool = False  # the MJCF's own fixed world cameras instead of a rig fitted to the mechanism
    width: int = Field(default=640, gt=0)
    height: int = Field(default=480, gt=0)
    depth_noise: str = "default"
    dataset_root: Path = Path(".obik/datasets")  # LearnRequest.dataset is read from under here, nowhere else
    # learning runs: the stamps of published frames (rendering runs as fast as it can); live: the rate
    fps: float = Field(default=30.0, gt=0)
    live: bool = False  # render the mechanism continuously on obik/sim/live, moved by obik/sim/command
    live_trajectory: str = ""  # what moves it until the first command ("": it stands at home), e.g. "multisine"
    live_frames: int = Field(default=300, ge=2)  # the trajectory's length (frames at SIM_FPS), played back and forth
    live_speed_rad_s: float = Field(
        default=1.0, gt=0
    )  # kinematic joints move toward their targets at up to these speeds
    live_speed_m_s: float = Field(default=0.25, gt=0)

    def sim_config(self, **run: Any) -> SimConfig:
        """The simulation of these settings' scene, rig, image size and depth noise, with ``run``'s fields
        (trajectory, frames, seed)."""
        return SimConfig(
            mjcf=self.mjcf,
            rig=self.rig,
            mjcf_cameras=self.mjcf_cameras,
            width=self.width,
            height=self.height,
            depth_noise=self.depth_noise,
            **run,
        )

"""The gateway's JSON bodies: strict (unknown fields, booleans or strings for numbers are refused with a 422)."""

from __future__ import annotations

from typing import Annotated

from pydantic import BaseModel, ConfigDict, Field, Strict

Coordinate = Annotated[float, Strict()]  # finiteness, count and range: KeypointObservation.parse
TRAJECTORY_PATTERN = r"^(static|sequential|multisine|single:[A-Za-z0-9_.:/-]{1,64})$"
MIN_FRAMES = 10  # motion frames learning needs (services.structure.learn.MIN_FRAMES)


class Strictly(BaseModel):
    model_config = ConfigDict(extra="forbid", strict=True)


class KeypointsRequest(Strictly):
    points: list[list[Coordinate] | None] = Field(description="one [x, y, z] (world metres) or null per model keypoint")


class LearnBody(Strictly):
    trajectory: str = Field("multisine", pattern=TRAJECTORY_PATTERN)
    frames: int = Field(150, ge=MIN_FRAMES, le=5000)
    static_frames: int = Field(40, ge=0, le=1000)
    force: bool = Field(False, description="make the learned model current even where it is worse than the current")


class EstimateResponse(BaseModel):
    model_version: str
    name: list[str]
    position: list[float | None]
    type: list[str]
    residual_mm: float | None
    latency_ms: float
    bodies_seen: list[int] = Field(description="the model's bodies with 3 or more of their keypoints seen")
    bodies_missing: list[int] = Field(description="the model's bodies with fewer")
    bodies_found: dict[int, bool] = Field(
        description="per model body (by id), whether the estimate found it: seen, and (a moving body) every joint "
        "value from the base to it given (a cold start gives no value the images do not bear out)"
    )


class ModelVersionEntry(BaseModel):
    version: str
    created: str = Field(description="when it was learned, ISO-8601")
    current: bool = Field(description="whether it is the current model (the one the gateway serves)")
    bodies: int
    joints: int


class ModelVersionList(BaseModel):
    current: str | None = Field(description="the current version, null where there is none")
    keep: int = Field(description="the most versions kept besides the current one (the oldest go first)")
    versions: list[ModelVersionEntry] = Field(description="every kept version, newest first")


class CurrentVersion(BaseModel):
    version: str = Field(description="the version now current")
    serving: bool = Field(description="whether this gateway already estimates with it")

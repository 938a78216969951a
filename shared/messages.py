"""Message types on the bus. Small messages travel as JSON; those with arrays as a binary header plus raw
buffers (see :mod:`shared.codec`). Arrays keep the conventions of :mod:`shared.geometry`."""

from __future__ import annotations

import re
from pathlib import Path
from typing import Annotated, Any, Literal

import msgspec
import numpy as np

NAME_PATTERN = r"^(?!.*\.\.)[A-Za-z0-9][A-Za-z0-9_.-]{0,63}\Z"
"""Every name that arrives from the bus or HTTP and may become part of a path or a key (run ids, camera ids,
model versions, file names): 1-64 characters of letters, digits, ``_``, ``.`` and ``-``, not starting with a
dot or a dash, and never ``..``. Refused by the codec (and :func:`check_name`) otherwise."""

Name = Annotated[str, msgspec.Meta(pattern=NAME_PATTERN)]
_NAME = re.compile(NAME_PATTERN)


class InvalidName(ValueError):
    """A name that does not match :data:`NAME_PATTERN`, or a path that would leave its root."""


def check_name(kind: str, value: object) -> str:
    """``value`` when it is a valid name (:data:`NAME_PATTERN`), else :class:`InvalidName` naming ``kind``."""
    if not isinstance(value, str) or not _NAME.match(value):
        raise InvalidName(f"invalid {kind} {value!r}: use 1-64 letters, digits, '_', '.' or '-' (no '..')")
    return value


def under(root: Path, *names: str) -> Path:
    """``root / name / ...`` for valid names, checked to stay under ``root`` (symbolic links resolved)."""
    path = Path(root).joinpath(*(check_name("path part", n) for n in names))
    base = Path(root).resolve()
    if not path.resolve().is_relative_to(base):
        raise InvalidName(f"{path} is outside {base}")
    return path


class CameraInfo(msgspec.Struct, frozen=True):
    """One calibrated camera, as in ``rig.yaml``: K (9,) row-major, D distortion, T_world_cam (16,)."""

    id: Name
    width: int
    height: int
    K: list[float]
    D: list[float]
    T_world_cam: list[float]


class Rig(msgspec.Struct, frozen=True):
    cameras: list[CameraInfo]


class LearnRequest(msgspec.Struct, frozen=True):
    """Start (or stop) a learning run: a static segment then an excitation trajectory, or the replay of a
    recorded dataset whose first ``static_frames`` frames show the mechanism standing still."""

    run_id: Name
    action: Literal["start", "stop"] = "start"
    trajectory: str = "multisine"
    frames: int = 150
    static_frames: int = 40
    seed: int = 0
    dataset: str | None = None  # a recorded dataset, relative to the simulator's dataset root
    force: bool = False  # make the learned model current even where it is worse than the current one


class RunStatus(msgspec.Struct, frozen=True):
    """Progress or failure of a learning run, reported by one service."""

    run_id: Name
    service: str
    state: Literal["running", "done", "failed"]
    stage: str
    message: str = ""


class SimJoints(msgspec.Struct, frozen=True):
    """The simulator's joints, beside the frames of a simulated run (so that what is learned from them can be
    scored): ``names`` and ``types`` ("revolute" | "prismatic") in one order; ``values`` (J,) radians or metres
    at a frame set, (T, J) over a run's frames in a TrackSet; ``axes`` and ``anchors`` (J, 3) world, at that
    frame set (in a TrackSet: at its reference frame)."""

    names: list[str]
    types: list[str]
    values: np.ndarray
    axes: np.ndarray
    anchors: np.ndarray


class FrameSet(msgspec.Struct, frozen=True):
    """All cameras at one timestep. ``rgb``: (C, H, W, 3) uint8; ``depth_mm``: (C, H, W) uint16, 0 = invalid;
    ``cameras``: their calibration, in the order of the arrays. ``segment`` says whether the frame belongs to
    the static (noise) part or the motion part of a run; the last frame of a run has ``last`` set and
    ``total`` says how many frames the run has. Live frame sets (``obik/sim/live``) have ``run_id`` "live",
    ``total`` 0 (no end), ``segment`` "motion" and ``stamp`` the wall-clock second they were rendered."""

    run_id: Name
    seq: int
    total: int
    stamp: float
    segment: Literal["static", "motion"]
    last: bool
    cameras: list[CameraInfo]
    rgb: np.ndarray
    depth_mm: np.ndarray
    force: bool = False  # the run's LearnRequest.force
    truth: SimJoints | None = None  # simulated runs only


class TrackSet(msgspec.Struct, frozen=True):
    """3D keypoint tracks of a run, fused over cameras; the first ``static_frames`` frames are the static
    segment. ``points``: (T, N, 3) float32 world metres (NaN where not observed); ``visible``: (T, N) bool;
    ``camera``: (N,) int16 index into ``cameras``; ``descriptors``: (N, 32) uint8; ``uv``: (T, N, 2) float32
    pixels; ``reference_rgb`` (C, H, W, 3) uint8 and ``reference_depth_mm`` (C, H, W) uint16: every camera's
    first motion frame, the model's reference frame. ``check_depth_mm`` (C, K, H, W) uint16: every camera's depth
    at the ``check_frames`` (K,) motion frames (0: the reference), what the learned bodies are checked against
    (:func:`shared.tracks.depth_check_frames`); None: not checked."""

    run_id: Name
    static_frames: int
    cameras: list[CameraInfo]
    points: np.ndarray
    visible: np.ndarray
    camera: np.ndarray
    descriptors: np.ndarray
    uv: np.ndarray
    reference_rgb: np.ndarray
    reference_depth_mm: np.ndarray
    force: bool = False  # the run's LearnRequest.force
    truth: SimJoints | None = None  # simulated runs whose every frame came with it
    check_frames: list[int] = []
    check_depth_mm: np.ndarray | None = None


class JointState(msgspec.Struct, frozen=True):
    """A joint estimate, shaped like ROS ``sensor_msgs/JointState`` (the HTTP response and ``obik/joints``).
    ``latency_ms``: from the image set's arrival (HTTP) or, for a live frame set, from its ``stamp`` to the
    estimate's publication. ``stamp`` and ``seq``: the live frame set estimated (None for HTTP image sets).
    ``anchored``: a live estimate found from the model's reference frame alone (the stream's first, or a
    re-anchoring while the mechanism stands still), not followed from the last frame set: free of the following's
    drift."""

    model_version: str
    name: list[str]
    position: list[float | None]  # null (None) where a joint is not observable: NaN in Python encodes as null
    type: list[str]
    residual_mm: float
    latency_ms: float
    bodies_seen: list[int] = []
    bodies_missing: list[int] = []
    bodies_found: dict[int, bool] = {}  # per model body: seen and, beyond the base, each joint value up to it given
    stamp: float | None = None  # seconds since the epoch, when the frame set was rendered (or captured)
    seq: int | None = None
    anchored: bool = False


class JointCommand(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """Position targets for the live simulator (``obik/sim/command``), by the simulator's joint names: radians
    (revolute) or metres (prismatic), within each joint's range. Joints not named keep their targets. An empty
    ``positions`` asks for the state without moving anything."""

    positions: dict[str, float] = {}


class SimState(msgspec.Struct, frozen=True):
    """How the live simulator's mechanism stands (the reply to a :class:`JointCommand`): the joints in one order,
    their ``positions`` now and the ``targets`` they move to, at ``stamp`` (seconds since the epoch). ``driven``
    per joint: "actuator" (an MJCF position actuator drives it) or "kinematic" (moved at up to the simulator's
    speed limit). ``mode``: "trajectory" (playing its trajectory) or "commanded"."""

    names: list[str]
    types: list[str]
    positions: list[float]
    targets: list[float]
    ranges: list[tuple[float, float]]
    driven: list[str]
    mode: Literal["trajectory", "commanded"]
    stamp: float


class ModelMessage(msgspec.Struct, frozen=True):
    """A learned model as JSON: ``model`` is the content of ``model.json``; ``sidecar`` the bytes of its
    ``.npz`` sidecar (base64 in JSON), so subscribers outside obik read plain JSON and the gateway gets the
    model and its arrays in one sample."""

    model: dict[str, Any]
    sidecar: bytes = b""
    reference: dict[Name, bytes] = {}  # PNG files of the reference frame: "<camera_id>_rgb", "<camera_id>_depth"


class ModelVersion(msgspec.Struct, frozen=True):
    """One kept version of the model (``model-<version>.json``): when it was learned, whether it is the current
    one, its bodies' and joints' counts."""

    version: Name
    created: str
    current: bool
    bodies: int
    joints: int


class ModelVersions(msgspec.Struct, frozen=True):
    """The kept versions, newest first (the answer on ``obik/model/versions``); ``keep``: the most that are kept
    besides the current one."""

    versions: list[ModelVersion]
    keep: int


class MakeCurrent(msgspec.Struct, frozen=True):
    """Make a kept version the current model (a query on ``obik/model/current``; a rollback)."""

    version: Name


class RegistryRefusal(msgspec.Struct, frozen=True):
    """Why the structure service could not answer a model registry query: ``unknown`` when no such version is
    kept, else the version is kept but cannot be read."""

    unknown: bool
    message: str


class ImageFile(msgspec.Struct, frozen=True):
    """One uploaded file of an image set, as the client sent it: its form field (``rgb_<camera>``,
    ``depth_<camera>``), content type and bytes ((n,) uint8)."""

    field: str
    content_type: str | None
    data: np.ndarray


class EstimateRequest(msgspec.Struct, frozen=True):
    """An uploaded image set for an estimate worker (a query on ``obik/estimate/<worker>``), to be estimated
    with model ``model_version``. ``stream``: the client's stream (None: a cold start); ``continues``: whether
    the stream's last image set was this worker's (else the worker starts the stream afresh)."""

    model_version: Name
    stream: Name | None
    continues: bool
    files: list[ImageFile]


class EstimateRefusal(msgspec.Struct, frozen=True):
    """Why an estimate worker did not estimate an image set: ``status``, the HTTP status the gateway answers
    with (413, 415, 422 the image set's fault; 503 the worker's), and a message naming the problem."""

    status: int
    message: str


MESSAGE_TYPES: tuple[type[msgspec.Struct], ...] = (
    CameraInfo,
    Rig,
    LearnRequest,
    RunStatus,
    FrameSet,
    TrackSet,
    JointState,
    JointCommand,
    SimState,
    ModelMessage,
    ModelVersion,
    ModelVersions,
    MakeCurrent,
    RegistryRefusal,
    ImageFile,
    EstimateRequest,
    EstimateRefusal,
)

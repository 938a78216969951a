import os
import time
from collections.abc import Callable

import pytest

os.environ.setdefault("MUJOCO_GL", "egl")


def wait_for(predicate: Callable[[], bool], timeout_s: float = 10.0, interval_s: float = 0.05) -> bool:
    """Poll ``predicate`` until it is true or ``timeout_s`` passes; returns its last value."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(interval_s)
    return predicate()


@pytest.fixture
def rng():
    import numpy as np

    return np.random.default_rng(12345)


def free_port() -> int:
    from shared.net import free_local_port

    return free_local_port()


def keypoint_rows(points) -> list:
    """(N, 3) keypoints as the JSON rows of ``POST /v1/estimate/keypoints``: null where not finite."""
    import numpy as np

    return [[float(v) for v in p] if np.isfinite(p).all() else None for p in np.asarray(points, float)]


def post_json(url: str, payload: dict, timeout: float = 10.0) -> dict:
    """POST ``payload`` as JSON over real HTTP and return the decoded answer."""
    import json
    import urllib.request

    req = urllib.request.Request(url, data=json.dumps(payload).encode(), headers={"content-type": "application/json"})
    with urllib.request.urlopen(req, timeout=timeout) as r:
        return json.loads(r.read())


def image_set_files(ds, k: int, cameras=None) -> dict:
    """Frame ``k`` of dataset ``ds`` as the multipart files of ``POST /v1/estimate`` (all cameras or ``cameras``)."""
    from shared.dataset import frame_name

    files = {}
    for c in ds.cameras if cameras is None else cameras:
        files[f"rgb_{c.id}"] = (f"{c.id}.png", (ds.root / c.id / "rgb" / frame_name(k)).read_bytes(), "image/png")
        files[f"depth_{c.id}"] = (f"{c.id}_d.png", (ds.root / c.id / "depth" / frame_name(k)).read_bytes(), "image/png")
    return files


@pytest.fixture(scope="session")
def image_model(tmp_path_factory):
    """A model learned from rendered images (the UR5 scene at 320x240, the shoulder lift moving; klt), for the
    image-set tests: its recording (a Dataset), the model, the recording's ground truth and the model's
    directory (a ModelStore). Rendered, tracked and learned once per test session."""
    import json

    import numpy as np

    from services.sim.recorder import record
    from services.sim.simulator import SimConfig, Simulation
    from services.structure.learn import learn
    from services.structure.model import build_model
    from services.structure.store import ModelStore
    from services.tracker.pipeline import TrackConfig, track_dataset
    from shared.dataset import Dataset, depth_to_mm

    tmp = tmp_path_factory.mktemp("img")
    root = record(
        Simulation.prepare(SimConfig(trajectory="single:shoulder_lift", frames=80, width=320, height=240, seed=3)),
        tmp / "ds",
    )
    ds = Dataset.open(root)
    tracks = track_dataset(ds, TrackConfig(points_per_camera=400))
    learned = learn(tracks)
    reference = {c.id: (ds.rgb(c.id, 0), depth_to_mm(np.nan_to_num(ds.depth(c.id, 0)))) for c in ds.cameras}
    ModelStore(tmp / "model").save(build_model(learned, tracks, list(ds.cameras), reference))
    model = ModelStore(tmp / "model").load()
    return ds, model, json.loads((root / "ground_truth.json").read_text()), tmp / "model"

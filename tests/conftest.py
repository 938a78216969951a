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

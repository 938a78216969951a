"""Hostile HTTP input (issue 26, items 5-9): every case answers with a clear 4xx, costs the server nothing it
need not spend, and makes up no values."""

import json
import struct
import time
import zlib
from dataclasses import replace

import numpy as np
import pytest
from fastapi.testclient import TestClient

from services.api import images
from services.api.app import create_app
from services.api.gateway import ModelHolder
from services.api.settings import ApiSettings
from tests.conftest import keypoint_rows

KEY = "s3cret-key"


def client(model=None, **settings):
    return TestClient(create_app(ApiSettings(**settings), ModelHolder(model)))


def png_header(width: int, height: int, bits: int = 8, colour: int = 2) -> bytes:
    """A PNG signature and IHDR chunk declaring ``width`` x ``height``, followed by a tiny bogus IDAT."""
    ihdr = struct.pack(">IIBBBBB", width, height, bits, colour, 0, 0, 0)
    chunk = lambda kind, data: struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data))  # noqa: E731
    return (
        images.PNG_SIGNATURE + chunk(b"IHDR", ihdr) + chunk(b"IDAT", zlib.compress(b"\0" * 1000)) + chunk(b"IEND", b"")
    )


def with_camera(model, width: int, height: int):
    """``model`` seen by one camera ``cam0`` of ``width`` x ``height`` pixels (no reference images)."""
    K = [50.0, 0, width / 2, 0, 50, height / 2, 0, 0, 1]
    camera = {"id": "cam0", "width": width, "height": height, "K": K, "T_world_cam": np.eye(4).ravel().tolist()}
    return replace(model, doc=dict(model.doc, cameras=[camera]), camera_ids=("cam0",))


def test_a_png_bomb_is_refused_from_its_header_without_decoding(one_joint_model, monkeypatch):
    _, model = one_joint_model
    model = with_camera(model, 64, 48)
    decoded = []
    monkeypatch.setattr(images.cv2, "imdecode", lambda *a: decoded.append(a))
    bomb = png_header(16000, 16000)
    files = {
        "rgb_cam0": ("a.png", bomb, "image/png"),
        "depth_cam0": ("d.png", png_header(16000, 16000, 16, 0), "image/png"),
    }
    start = time.perf_counter()
    r = client(model).post("/v1/estimate", files=files)
    assert r.status_code == 422 and "16000x16000" in r.json()["detail"] and "64x48" in r.json()["detail"]
    assert decoded == [] and time.perf_counter() - start < 1.0


def test_the_key_is_checked_in_constant_time_before_the_body_is_read(one_joint_model, monkeypatch):
    _, model = one_joint_model
    compared = []
    import services.api.limits as limits

    monkeypatch.setattr(limits.hmac, "compare_digest", lambda a, b: compared.append((a, b)) or a == b)
    app = create_app(ApiSettings(api_key=KEY), ModelHolder(model))
    body_reads = []

    async def receive():
        body_reads.append(1)
        return {"type": "http.request", "body": b"x" * 1000, "more_body": False}

    sent = []

    async def send(message):
        sent.append(message)

    scope = {
        "type": "http",
        "method": "POST",
        "path": "/v1/estimate/keypoints",
        "root_path": "",
        "query_string": b"",
        "headers": [(b"content-type", b"application/json"), (b"authorization", b"Bearer wrong")],
        "http_version": "1.1",
        "scheme": "http",
        "server": ("127.0.0.1", 80),
        "client": ("127.0.0.1", 1),
    }
    import asyncio

    asyncio.run(app(scope, receive, send))
    assert sent[0]["status"] == 401 and body_reads == [] and compared == [(b"Bearer wrong", f"Bearer {KEY}".encode())]


def test_metrics_and_docs_need_the_key_and_probes_stay_open(one_joint_model):
    _, model = one_joint_model
    c = client(model, api_key=KEY)
    for path in ("/metrics", "/docs", "/openapi.json", "/redoc", "/v1/model"):
        assert c.get(path).status_code == 401, path
        assert c.get(path, headers={"Authorization": f"Bearer {KEY}"}).status_code == 200, path
    assert c.get("/healthz").status_code == 200 and c.get("/readyz").status_code == 200


def test_random_paths_make_one_metrics_series(one_joint_model):
    _, model = one_joint_model
    c = client(model)
    for i in range(200):
        assert c.get(f"/no/such/{i}-{i * 7919}").status_code == 404
    text = c.get("/metrics").text
    series = [line for line in text.splitlines() if line.startswith("obik_requests_total{")]
    assert any('route="unmatched",status="404"} 200.0' in s for s in series)
    assert len(series) <= 3, series


def test_huge_keypoints_are_refused_not_answered_with_zeros(two_joint_model):
    m, model = two_joint_model
    rows = keypoint_rows(m.tracks.points[5])
    rows[0] = [1e300, 0.0, 0.0]
    r = client(model).post("/v1/estimate/keypoints", json={"points": rows})
    assert r.status_code == 422 and "keypoint 0" in r.json()["detail"]


def test_the_estimator_does_not_turn_overflowing_observations_into_values(two_joint_model):
    from services.structure.estimator import estimate

    _, model = two_joint_model
    Y = np.full((len(model.kinematics.X), 3), 1e300)
    est = estimate(model.kinematics, Y, np.ones(len(Y), bool))
    assert np.isnan(est.positions).all()


BAD = [
    ("duplicate JSON key", "/v1/estimate/keypoints", {"content": b'{"points": [], "points": []}'}, 422, "duplicate"),
    (
        "jsonx",
        "/v1/estimate/keypoints",
        {"content": b'{"points": []}', "ct": "application/jsonx"},
        415,
        "application/json",
    ),
    ("unknown learn field", "/v1/learn", {"json": {"gamma": 0.5}}, 422, "gamma"),
    ("mjcf in learn", "/v1/learn", {"json": {"mjcf": "/etc/passwd"}}, 422, "mjcf"),
    ("one frame", "/v1/learn", {"json": {"frames": 1}}, 422, "frames"),
    ("unknown trajectory", "/v1/learn", {"json": {"trajectory": "../../x"}}, 422, "trajectory"),
    ("string frames", "/v1/learn", {"json": {"frames": "150"}}, 422, "frames"),
    ("boolean coordinate", "/v1/estimate/keypoints", {"json": {"points": [[True, 0.0, 0.0]]}}, 422, "points"),
    ("string coordinate", "/v1/estimate/keypoints", {"json": {"points": [["1.0", 0.0, 0.0]]}}, 422, "points"),
]


@pytest.mark.parametrize(("name", "path", "kwargs", "status", "message"), BAD, ids=[b[0] for b in BAD])
def test_strict_bodies(two_joint_model, name, path, kwargs, status, message):
    _, model = two_joint_model
    kwargs = dict(kwargs)
    headers = {"content-type": kwargs.pop("ct", "application/json")}
    r = client(model).post(path, headers=headers, **kwargs)
    assert r.status_code == status, r.text
    assert message in json.dumps(r.json()["detail"])


def test_a_field_given_twice_is_refused(two_joint_model):
    _, model = two_joint_model
    model = with_camera(model, 8, 8)
    png = png_header(8, 8)
    files = [
        ("rgb_cam0", ("a.png", png, "image/png")),
        ("rgb_cam0", ("b.png", png, "image/png")),
        ("depth_cam0", ("d.png", png_header(8, 8, 16, 0), "image/png")),
    ]
    r = client(model).post("/v1/estimate", files=files)
    assert r.status_code == 422 and "given twice" in r.json()["detail"]

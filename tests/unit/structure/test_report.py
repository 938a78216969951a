"""The model report: its figures show the model's data (keypoint colours are their bodies', the sorted
dissimilarity matrix is block-diagonal for the clusters), the page names them, and `obik learn` and
`obik report` write it."""

from __future__ import annotations

import dataclasses
import re

import cv2
import numpy as np
import pytest

from services.cli import main
from services.structure import evaluate as ev
from services.structure import report
from services.structure.learn import learn
from services.structure.model import build_model, figures_arrays
from services.structure.report_truth import against_truth
from services.structure.store import ModelStore
from shared.tracks import save_tracks
from tests.unit.structure.synthetic import Joint, chain

W, H = 320, 240


@pytest.fixture(scope="module")
def learned():
    m = chain([Joint("revolute", (0, 0, 1), (0, 0, 0.15)), Joint("revolute", (0, 1, 0), (0, 0, 0.45), cycles=1.5)])
    L = learn(m.tracks)
    model = build_model(L, m.tracks, [])
    # one camera's reference image, keypoints on a grid 8 px apart (their discs of radius 3 do not touch)
    n = model.kinematics.X.shape[0]
    grid = np.stack(np.meshgrid(np.arange(12, W - 12, 8), np.arange(12, H - 12, 8)), -1).reshape(-1, 2)[:n]
    image = np.full((H, W, 3), 40, np.uint8)
    png = cv2.imencode(".png", image)[1]
    model = dataclasses.replace(
        model,
        camera=np.zeros(n, int),
        uv=grid.astype(np.float32),
        camera_ids=("cam0",),
        reference={"cam0_rgb": bytes(png)},
    )
    return m, L, model


def test_keypoints_are_drawn_in_their_bodies_colours_and_unassigned_ones_grey(learned):
    _, _, model = learned
    body = model.kinematics.body.copy()
    body[:5] = -1  # a few unassigned
    model = dataclasses.replace(model, kinematics=dataclasses.replace(model.kinematics, body=body))
    files = report.build(model)
    img = cv2.cvtColor(
        cv2.imdecode(np.frombuffer(files["keypoints_cam0.png"], np.uint8), cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB
    )
    for i, (u, v) in enumerate(np.rint(model.uv).astype(int)):
        want = report.UNASSIGNED if body[i] < 0 else report.rgb8(int(body[i]))
        assert tuple(img[v, u]) == want, i
    assert len({report.rgb8(b) for b in range(3)}) == 3  # bodies tell apart


def test_an_unseen_surface_is_ringed_in_its_cameras_image(learned):
    _, _, model = learned
    unseen = {
        "kind": "unseen_surface",
        "bodies": [],
        "message": "camera cam0: a surface ...",
        "evidence": {"camera": "cam0", "pixels": 314, "pixel_u": 160.0, "pixel_v": 120.0},
    }
    other = {**unseen, "evidence": {**unseen["evidence"], "camera": "cam9", "pixel_u": 60.0}}
    doc = {**model.doc, "diagnostics": [*model.doc.get("diagnostics", []), unseen, other]}
    img = report.keypoint_image(dataclasses.replace(model, doc=doc), 0)
    magenta = np.all(img == report.UNSEEN, axis=-1)
    v, u = np.nonzero(magenta)
    r = np.hypot(u - 160, v - 120)
    assert len(r) > 50 and r.min() >= 14 and r.max() <= 18, (len(r), r.min(), r.max())  # radius sqrt(314/pi) + 6
    assert not magenta[:, :100].any()  # the other camera's surface is not drawn here


def test_the_sorted_dissimilarity_matrix_is_block_diagonal_for_the_clusters(learned):
    _, L, model = learned
    figures = figures_arrays(L)
    files = report.build(model, figures)
    img = cv2.imdecode(np.frombuffer(files["dissimilarity.png"], np.uint8), cv2.IMREAD_GRAYSCALE).astype(float)
    labels = figures["labels"][figures["q_order"]]
    assert img.shape == (len(labels), len(labels))  # under MATRIX_MAX: one pixel per keypoint pair
    same = labels[:, None] == labels[None, :]
    clustered = (labels[:, None] >= 0) & (labels[None, :] >= 0)
    lines = np.zeros_like(same)
    edges = np.flatnonzero(np.diff(labels) != 0) + 1
    lines[edges, :] = lines[:, edges] = True  # the white separators
    inside, across = img[same & clustered & ~lines], img[~same & clustered & ~lines]
    # viridis, as grey: q = 0 is 30, q = 1 is 230; pairs on one body have q spread over [0, 1) (an F-test's
    # p-value under its null), pairs across bodies q near 1 (measured: means 75 and 209)
    assert inside.mean() + 100 < across.mean() and across.mean() > 180
    assert (img[lines] == 255).all()


def test_the_page_names_its_figures_bodies_joints_and_diagnostics(learned):
    _, L, model = learned
    files = report.build(model, figures_arrays(L))
    page = files["index.html"].decode()
    shown = re.findall(r'<img src="([^"]+)"', page)
    assert sorted(shown) == sorted(n for n in files if n.endswith(".png"))
    assert {"dendrogram.png", "singular_values.png", "chain.png", "dissimilarity.png", "keypoints_cam0.png"} <= set(
        shown
    )
    for n in shown:
        assert cv2.imdecode(np.frombuffer(files[n], np.uint8), cv2.IMREAD_COLOR) is not None
    for b in model.doc["bodies"]:
        assert f"body {b['id']}: {b['keypoints']}" in page
    for j in model.doc["joints"]:
        assert f"<td>{j['name']}</td><td>{j['type']}</td>" in page


def test_learn_writes_the_report_and_report_rebuilds_it(tmp_path, learned, capsys):
    m, _, _ = learned
    save_tracks(tmp_path / "t.npz", m.tracks)
    assert main(["learn", "--tracks", str(tmp_path / "t.npz"), "--out", str(tmp_path / "model")]) == 0
    out = tmp_path / "model" / "report"
    names = sorted(p.name for p in out.iterdir())
    assert "index.html" in names and "dendrogram.png" in names and "dissimilarity.png" in names
    (out / "stale.png").write_bytes(b"x")
    (out / "index.html").unlink()
    assert main(["report", "--model", str(tmp_path / "model")]) == 0
    assert sorted(p.name for p in out.iterdir()) == names
    store = ModelStore(tmp_path / "model")
    assert set(store.figures(store.load())) >= {"linkage", "q_sorted", "q_order", "labels"}
    capsys.readouterr()
    assert main(["report", "--model", str(tmp_path / "none")]) == 2
    assert "none" in capsys.readouterr().err


def test_the_gateway_serves_the_report_of_its_model_as_one_page(learned):
    from fastapi.testclient import TestClient

    from services.api.app import create_app
    from services.api.gateway import ModelHolder
    from services.api.settings import ApiSettings

    _, _, model = learned
    assert TestClient(create_app(ApiSettings(), ModelHolder(None))).get("/v1/model/report").status_code == 503
    r = TestClient(create_app(ApiSettings(), ModelHolder(model))).get("/v1/model/report")
    assert r.status_code == 200 and r.headers["content-type"].startswith("text/html")
    images = re.findall(r'<img src="data:image/png;base64,([^"]+)"', r.text)
    assert len(images) == 3  # the keypoints, the singular values, the chain: no learning arrays on a served model
    assert model.version in r.text


def test_joints_are_plotted_against_the_ground_truth_they_stand_for(learned):
    """Learned joint values beside the simulator's: each learned joint is matched by its axis to the true joint it
    stands for (here the truth is listed in the other order, one axis flipped), and the errors are the values'."""
    m, L, model = learned
    joints = model.doc["joints"]
    truths = [
        ev.JointTruth(
            "elbow", "revolute", "", -np.asarray(joints[1]["axis"]), np.asarray(joints[1]["point"]), -m.values[:, 1]
        ),
        ev.JointTruth(
            "yaw", "revolute", "", np.asarray(joints[0]["axis"]), np.asarray(joints[0]["point"]), m.values[:, 0]
        ),
    ]
    figures = figures_arrays(L) | ev.truth_arrays(truths)
    rows = against_truth(joints, figures)
    assert [(r.joint, r.truth) for r in rows] == [(joints[0]["name"], "yaw"), (joints[1]["name"], "elbow")]
    for r, t in zip(rows, (m.values[:, 0], -m.values[:, 1]), strict=True):
        assert r.median < 0.5 and r.p95 < 1.5  # deg: the synthetic chain's 1 mm noise
        np.testing.assert_allclose(r.true, np.degrees(t), atol=1e-3)
        assert np.nanmedian(np.abs(r.learned - r.true)) == pytest.approx(r.median, abs=1e-6)
    files = report.build(model, figures)
    assert "joints_truth.png" in files and "Against ground truth" in files["index.html"].decode()
    assert "joints_truth.png" not in report.build(model, figures_arrays(L))  # no ground truth, no such figure

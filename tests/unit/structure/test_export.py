"""URDF and MJCF export: MuJoCo loads both, a ROS URDF parser reads the URDF, and the exported MJCF's forward
kinematics at joint values estimated on held-out frames puts the keypoints where they were observed."""

from __future__ import annotations

import dataclasses
import io
import zipfile

import mujoco
import numpy as np
import pytest
from fastapi.testclient import TestClient
from scipy.spatial import Delaunay
from urdf_parser_py import urdf

from services.api.app import create_app
from services.api.gateway import ModelHolder
from services.api.settings import ApiSettings
from services.cli import main
from services.estimation.sequence import estimate_sequence
from services.structure import export as ex
from services.structure.learn import learn
from services.structure.model import build_model
from services.structure.store import ModelStore
from tests.unit.structure.synthetic import Joint, chain

JOINTS = [
    Joint("revolute", (0, 1, 0), (0, 0, 0.15)),
    Joint("prismatic", (1, 0, 0), amplitude=0.15, cycles=1.3),
    Joint("revolute", (0, 0.6, 0.8), (0.05, 0, 0.75), cycles=0.8),
]
HELD_OUT = [Joint(j.type, j.axis, j.point, j.amplitude * 0.8, j.cycles * 1.7) for j in JOINTS]


@pytest.fixture(scope="module")
def learned_model():
    m = chain(JOINTS, frames=120, rng=np.random.default_rng(3))
    return build_model(learn(m.tracks), m.tracks, [])


def _keypoints_by_fk(mj: mujoco.MjModel, model, q: np.ndarray) -> np.ndarray:
    """Where the exported model's bodies put the learned keypoints at joint values ``q`` (F, J): body frames at
    q = 0 give the keypoints' link coordinates."""
    data = mujoco.MjData(mj)
    adr = [mj.joint(name).qposadr[0] for name in model.joint_names]
    mujoco.mj_kinematics(mj, data)
    body_of = {b: mj.body(f"body_{b}").id for b in np.unique(model.kinematics.body[model.kinematics.body >= 0])}
    on = model.kinematics.body >= 0
    local = np.full_like(model.kinematics.X, np.nan)
    for b, i in body_of.items():
        sel = model.kinematics.body == b
        local[sel] = model.kinematics.X[sel] - data.xpos[i]
    out = np.full((len(q), len(local), 3), np.nan)
    for f, row in enumerate(q):
        data.qpos[adr] = row
        mujoco.mj_kinematics(mj, data)
        for b, i in body_of.items():
            sel = on & (model.kinematics.body == b)
            out[f, sel] = local[sel] @ data.xmat[i].reshape(3, 3).T + data.xpos[i]
    return out


def test_mjcf_forward_kinematics_reproduces_held_out_keypoints(learned_model):
    mj = mujoco.MjModel.from_xml_string(ex.to_mjcf(ex.export(learned_model)))
    assert mj.njnt == 3
    assert [mujoco.mjtJoint(t).name for t in mj.jnt_type] == ["mjJNT_HINGE", "mjJNT_SLIDE", "mjJNT_HINGE"]
    held = chain(HELD_OUT, frames=60, rng=np.random.default_rng(3))  # the same keypoints, another motion
    q = estimate_sequence(learned_model, held.tracks.points, held.tracks.visible).positions
    assert np.isfinite(q).all()
    predicted = _keypoints_by_fk(mj, learned_model, q)
    seen = held.tracks.visible & (learned_model.kinematics.body >= 0)
    residual = np.linalg.norm(predicted - held.tracks.points, axis=-1)[seen]
    assert np.median(residual) < 0.003  # 1 mm noise per axis: a median of about 1.6 mm
    # the joint limits are the range seen in learning; a slide is metres, a hinge radians
    for k, j in enumerate(learned_model.doc["joints"]):
        np.testing.assert_allclose(mj.jnt_range[k], j["range"], atol=1e-6)


def test_urdf_parses_with_a_ros_parser_and_loads_in_mujoco_like_the_mjcf(learned_model, tmp_path):
    exported = ex.export(learned_model)
    text = ex.to_urdf(exported)
    robot = urdf.URDF.from_xml_string(text)
    assert robot.get_root() == "body_0"
    assert robot.get_chain("body_0", "body_3", links=False) == ["joint_1", "joint_2", "joint_3"]
    for j, doc in zip(robot.joints, learned_model.doc["joints"], strict=True):
        assert j.type == doc["type"]
        np.testing.assert_allclose(j.axis, doc["axis"], atol=1e-9)
        assert (j.limit.lower, j.limit.upper) == pytest.approx(tuple(doc["range"]))
    # a revolute joint's origin lies on its learned axis
    origin = np.zeros(3)
    for j, doc in zip(robot.joints, learned_model.doc["joints"], strict=True):
        origin = origin + np.asarray(j.origin.xyz)
        if doc["type"] == "revolute":
            off = origin - np.asarray(doc["point"])
            assert np.linalg.norm(off - (off @ np.asarray(doc["axis"])) * np.asarray(doc["axis"])) < 1e-9

    (tmp_path / "robot.urdf").write_text(text)
    for name, data in ex.meshes(exported).items():
        (tmp_path / name).write_bytes(data)
    from_urdf = mujoco.MjModel.from_xml_path(str(tmp_path / "robot.urdf"))
    from_mjcf = mujoco.MjModel.from_xml_string(ex.to_mjcf(exported))
    assert from_urdf.nmesh == from_mjcf.nmesh == 4  # MuJoCo's URDF loader fuses the fixed root into the world
    q = np.array([0.3, -0.05, 0.7])
    poses = []
    for mj in (from_urdf, from_mjcf):
        data = mujoco.MjData(mj)
        data.qpos[[mj.joint(f"joint_{k + 1}").qposadr[0] for k in range(3)]] = q
        mujoco.mj_kinematics(mj, data)
        poses.append(
            [np.r_[data.xpos[mj.body(f"body_{b}").id], data.xmat[mj.body(f"body_{b}").id]] for b in range(1, 4)]
        )
    np.testing.assert_allclose(poses[0], poses[1], atol=1e-6)


def test_hulls_hold_their_bodies_keypoints(learned_model):
    exported = ex.export(learned_model)
    kin = learned_model.kinematics
    for link in exported.links:
        assert link.hull is not None and link.hull.volume > 0
        X = kin.X[kin.body == link.body] - link.origin
        inside = Delaunay(link.hull.vertices).find_simplex(X) >= 0
        assert inside.mean() > 0.9  # all but the trimmed outliers (the joggle moves vertices by ~1e-11)


def test_export_cli_writes_urdf_with_meshes_and_mjcf(learned_model, tmp_path, capsys):
    model_dir = tmp_path / "model"
    ModelStore(model_dir).save(learned_model, {})
    assert main(["export", "--model", str(model_dir), "--format", "urdf", "--out", str(tmp_path / "x" / "r.urdf")]) == 0
    assert sorted(p.name for p in (tmp_path / "x").glob("*.stl")) == [f"r_body_{b}.stl" for b in range(4)]
    mujoco.MjModel.from_xml_path(str(tmp_path / "x" / "r.urdf"))
    assert main(["export", "--model", str(model_dir), "--format", "mjcf", "--out", str(tmp_path / "r.xml")]) == 0
    assert mujoco.MjModel.from_xml_path(str(tmp_path / "r.xml")).njnt == 3
    assert "joint_3 (revolute)" in capsys.readouterr().err


def test_export_cli_names_a_missing_model(tmp_path, capsys):
    assert (
        main(["export", "--model", str(tmp_path / "none"), "--format", "mjcf", "--out", str(tmp_path / "r.xml")]) == 2
    )
    err = capsys.readouterr().err
    assert "none" in err and "Traceback" not in err
    assert not (tmp_path / "r.xml").exists()


def test_a_model_whose_keypoints_are_too_few_for_a_hull_still_exports(learned_model):
    kin = learned_model.kinematics
    body = kin.body.copy()
    body[np.flatnonzero(body == 3)[3:]] = -1  # body 3 keeps 3 keypoints: no hull
    thin = dataclasses.replace(learned_model, kinematics=dataclasses.replace(kin, body=body))
    exported = ex.export(thin)
    assert exported.links[3].hull is None
    mj = mujoco.MjModel.from_xml_string(ex.to_mjcf(exported))
    assert mj.nmesh == 3 and mj.body("body_3").mass[0] == pytest.approx(ex.MIN_MASS)
    assert urdf.URDF.from_xml_string(ex.to_urdf(exported)).links[3].visual is None


def test_gateway_serves_the_exports_of_the_model_it_serves(learned_model, tmp_path):
    c = TestClient(create_app(ApiSettings(), ModelHolder(None)))
    assert c.get("/v1/model/urdf").status_code == 503  # no model yet, as for the estimates
    holder = ModelHolder(learned_model)
    c = TestClient(create_app(ApiSettings(), holder))
    r = c.get("/v1/model/mjcf")
    assert r.status_code == 200 and r.headers["content-type"].startswith("application/xml")
    assert mujoco.MjModel.from_xml_string(r.text).njnt == 3
    r = c.get("/v1/model/urdf")
    assert r.status_code == 200 and r.headers["etag"] == f'"{learned_model.version}"'
    assert [j.name for j in urdf.URDF.from_xml_string(r.text).joints] == ["joint_1", "joint_2", "joint_3"]
    with zipfile.ZipFile(io.BytesIO(c.get("/v1/model/urdf.zip").content)) as z:
        z.extractall(tmp_path)
    assert mujoco.MjModel.from_xml_path(str(tmp_path / "robot.urdf")).nmesh == 4
    assert 'obik_requests_total{route="/v1/model/urdf.zip",status="200"} 1.0' in c.get("/metrics").text

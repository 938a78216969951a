import json

import msgspec
import numpy as np
import pytest

from shared import codec
from shared import messages as m

VERSION = m.ModelVersion(version="v1", created="2026-12-20T10:00:00+00:00", current=True, bodies=3, joints=2)
CAM = m.CameraInfo(id="cam0", width=4, height=3, K=[1.0] * 9, D=[0.0] * 5, T_world_cam=[0.0] * 16)


def _truth(rng, frames: int | None):
    values = rng.normal(size=(2,) if frames is None else (frames, 2))
    return m.SimJoints(["yaw", "lift"], ["revolute", "prismatic"], values, rng.normal(size=(2, 3)), np.zeros((2, 3)))


def _examples(rng):
    return {
        m.CameraInfo: CAM,
        m.Rig: m.Rig(cameras=[CAM, CAM]),
        m.LearnRequest: m.LearnRequest(run_id="r1", trajectory="single:elbow", frames=10, static_frames=2),
        m.RunStatus: m.RunStatus(run_id="r1", service="tracker", state="failed", stage="track", message="x"),
        m.FrameSet: m.FrameSet(
            run_id="r1",
            seq=3,
            total=4,
            stamp=0.25,
            segment="motion",
            last=True,
            cameras=[CAM, CAM],
            rgb=rng.integers(0, 255, (2, 3, 4, 3), dtype=np.uint8),
            depth_mm=rng.integers(0, 5000, (2, 3, 4), dtype=np.uint16),
            truth=_truth(rng, None),
        ),
        m.TrackSet: m.TrackSet(
            run_id="r1",
            static_frames=2,
            cameras=[CAM],
            points=rng.normal(size=(5, 7, 3)).astype(np.float32),
            visible=rng.random((5, 7)) > 0.5,
            camera=np.zeros(7, np.int16),
            descriptors=rng.integers(0, 255, (7, 32), dtype=np.uint8),
            uv=rng.normal(size=(5, 7, 2)).astype(np.float32),
            reference_rgb=rng.integers(0, 255, (1, 3, 4, 3), dtype=np.uint8),
            reference_depth_mm=rng.integers(0, 5000, (1, 3, 4), dtype=np.uint16),
            truth=_truth(rng, 5),
            check_frames=[1, 2],
            check_depth_mm=rng.integers(0, 5000, (1, 2, 3, 4), dtype=np.uint16),
        ),
        m.JointState: m.JointState(
            model_version="v1",
            name=["j"],
            position=[0.5],
            type=["revolute"],
            residual_mm=1.0,
            latency_ms=2.0,
            stamp=1.5e9,
            seq=7,
            anchored=True,
        ),
        m.JointCommand: m.JointCommand(positions={"shoulder": 0.5, "lift": -0.02}),
        m.SimState: m.SimState(
            names=["shoulder", "lift"],
            types=["revolute", "prismatic"],
            positions=[0.1, 0.0],
            targets=[0.5, -0.02],
            ranges=[(-1.0, 1.0), (-0.1, 0.1)],
            driven=["kinematic", "actuator"],
            mode="commanded",
            stamp=1.5e9,
        ),
        m.ModelMessage: m.ModelMessage(model={"format": "obik.model/1", "bodies": []}, sidecar=b"\x00\x01npz"),
        m.ModelVersion: VERSION,
        m.ModelVersions: m.ModelVersions(versions=[VERSION, msgspec.structs.replace(VERSION, version="v0")], keep=20),
        m.MakeCurrent: m.MakeCurrent(version="v1"),
        m.RegistryRefusal: m.RegistryRefusal(unknown=True, message="no model version 'v9' is kept"),
        m.ImageFile: _file(rng, "rgb_cam0", "image/png"),
        m.EstimateRequest: m.EstimateRequest(
            model_version="v1",
            stream="client-1",
            continues=True,
            files=[_file(rng, "rgb_cam0", "image/png"), _file(rng, "depth_cam0", None)],
        ),
        m.EstimateRefusal: m.EstimateRefusal(status=413, message="depth_cam0 is over 8 MiB"),
    }


def _file(rng, field: str, content_type: str | None) -> m.ImageFile:
    return m.ImageFile(field, content_type, rng.integers(0, 255, 37, dtype=np.uint8))


def _assert_same(a, b):
    assert type(a) is type(b)
    for field in a.__struct_fields__:
        x, y = getattr(a, field), getattr(b, field)
        if isinstance(x, np.ndarray):
            assert x.dtype == y.dtype and x.shape == y.shape
            np.testing.assert_array_equal(x, y)
        elif isinstance(x, msgspec.Struct):
            _assert_same(x, y)
        elif isinstance(x, list) and x and isinstance(x[0], msgspec.Struct):
            assert len(x) == len(y)
            for u, v in zip(x, y, strict=True):
                _assert_same(u, v)
        else:
            assert x == y


def test_a_frame_set_without_ground_truth_round_trips(rng):
    msg = msgspec.structs.replace(_examples(rng)[m.FrameSet], truth=None)
    assert codec.decode(codec.encode(msg), m.FrameSet).truth is None


@pytest.mark.parametrize("msg_type", m.MESSAGE_TYPES, ids=lambda t: t.__name__)
def test_every_message_round_trips(msg_type, rng):
    msg = _examples(rng)[msg_type]
    _assert_same(codec.decode(codec.encode(msg), msg_type), msg)


def test_small_messages_are_plain_json(rng):
    payload = codec.encode(_examples(rng)[m.JointState])
    assert json.loads(payload)["position"] == [0.5]


def test_a_joint_not_observable_travels_as_null_and_decodes(rng):
    msg = msgspec.structs.replace(_examples(rng)[m.JointState], position=[float("nan")])
    payload = codec.encode(msg)
    assert json.loads(payload)["position"] == [None]
    assert codec.decode(payload, m.JointState).position == [None]


def test_array_messages_use_the_binary_framing(rng):
    msg = _examples(rng)[m.FrameSet]
    payload = codec.encode(msg)
    assert payload.startswith(codec.MAGIC)
    assert len(payload) > msg.rgb.nbytes + msg.depth_mm.nbytes


def test_non_contiguous_arrays_round_trip(rng):
    msg = _examples(rng)[m.TrackSet]
    msg = msgspec.structs.replace(msg, points=np.asfortranarray(msg.points)[:, ::2])
    _assert_same(codec.decode(codec.encode(msg), m.TrackSet), msg)


@pytest.mark.parametrize("payload", [b"", b"{", b'{"run_id": 1}', codec.MAGIC + b"\xff\xff\xff\xff{}"])
def test_bad_payloads_raise_codec_error(payload):
    with pytest.raises(codec.CodecError):
        codec.decode(payload, m.RunStatus)


def test_truncated_buffers_are_detected(rng):
    payload = codec.encode(_examples(rng)[m.FrameSet])
    with pytest.raises(codec.CodecError, match="past the end"):
        codec.decode(payload[:-10], m.FrameSet)

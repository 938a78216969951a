"""Live mode benchmark: the local stack with the simulator live (``SIM_LIVE``, a multisine trajectory played back
and forth) and the api following its frame sets with a learned model; for ``--seconds``, the frame sets per second
the simulator reaches, the estimates per second on ``obik/joints``, the latency from a frame set's stamp to its
estimate's arrival (p50, p95) and the joint errors against the truth riding beside the frames (each learned joint
matched to the true joint it follows best, values relative to the home pose, the model's reference).
Run: ``python -m bench.live --model DIR [--mjcf FILE] [--fps 10] [--seconds 60]`` (``DIR`` learned by ``obik
demo`` on the same scene and image size, e.g. ``.obik/demo/model``)."""

from __future__ import annotations

import argparse
import os
import tempfile
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np

from bench.report import emit
from services import stack
from services.sim.scene import build_scene
from services.structure.model_codec import Model
from services.structure.store import ModelStore
from shared import codec, topics
from shared.bus import BusSettings, open_session
from shared.messages import FrameSet, JointState
from shared.net import free_local_port
from shared.rig import cameras_from_dicts, save_rig

WARM_UP_S = 20.0  # the scene prepared and the first (cold) estimate made before measuring


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--model", type=Path, default=Path(".obik/demo/model"))
    ap.add_argument("--mjcf", type=Path)
    ap.add_argument("--fps", type=float, default=10.0)
    ap.add_argument("--seconds", type=float, default=60.0)
    args = ap.parse_args()
    model = ModelStore(args.model).load()
    cameras = cameras_from_dicts(model.doc["cameras"])
    extra = {"SIM_LIVE_TRAJECTORY": "multisine", "SIM_LIVE_FRAMES": "600"}
    with live_stack(model, args.fps, args.mjcf, extra) as cfg:
        results = measure(cfg, args.seconds)
    home = build_scene(args.mjcf, None, texture=False, rng=np.random.default_rng(0)).home
    emit("live", {"cameras": len(cameras), "size": f"{cameras[0].width}x{cameras[0].height}", **score(results, home)})


@contextmanager
def live_stack(
    model: Model, fps: float, mjcf: Path | None, extra: dict[str, str] | None = None
) -> Iterator[stack.StackConfig]:
    """The local stack with the simulator live at ``fps`` (``mjcf``'s mechanism, the built-in arm for None) seen
    by ``model``'s cameras, and the api following it with ``model``; ``extra`` settings besides."""
    cameras = cameras_from_dicts(model.doc["cameras"])
    with tempfile.TemporaryDirectory() as tmp_name:
        tmp = Path(tmp_name)
        save_rig(tmp / "rig.yaml", cameras)
        ModelStore(tmp / "api-model").save(model)
        env = {
            "SIM_LIVE": "true",
            "SIM_FPS": str(fps),
            "SIM_RIG": str(tmp / "rig.yaml"),
            "SIM_WIDTH": str(cameras[0].width),
            "SIM_HEIGHT": str(cameras[0].height),
            "API_MODEL_DIR": str(tmp / "api-model"),
            "API_PORT": str(free_local_port()),
            "STRUCTURE_MODEL_DIR": str(tmp / "structure"),
            "TRACKER_WORK_DIR": str(tmp / "runs"),
            **({"SIM_MJCF": str(mjcf.resolve())} if mjcf else {}),
            **(extra or {}),
        }
        cfg = stack.StackConfig(run_dir=tmp / "stack", port=free_local_port(), timeout_s=90)
        stack.up(cfg, env)
        try:
            yield cfg
        finally:
            stack.down(cfg)


def measure(cfg: stack.StackConfig, seconds: float) -> dict[str, list]:
    frames: list[tuple[float, int]] = []  # (arrival, seq)
    truth: dict[int, np.ndarray] = {}
    states: list[tuple[float, JointState]] = []
    lock = threading.Lock()
    measuring = threading.Event()

    def on_frames(sample) -> None:
        f = codec.decode(sample.payload.to_bytes(), FrameSet)
        with lock:
            truth[f.seq] = np.array(f.truth.values)
            if measuring.is_set():
                frames.append((time.time(), f.seq))

    def on_joints(sample) -> None:
        s = codec.decode(sample.payload.to_bytes(), JointState)
        if measuring.is_set() and s.stamp is not None:
            with lock:
                states.append((time.time(), s))

    with open_session(BusSettings(connect=[cfg.endpoint], connect_timeout_ms=5000)) as session:
        subs = [
            session.declare_subscriber(topics.SIM_LIVE, on_frames),
            session.declare_subscriber(topics.JOINTS, on_joints),
        ]
        time.sleep(WARM_UP_S)
        measuring.set()
        time.sleep(seconds)
        measuring.clear()
        for s in subs:
            s.undeclare()
    return {"frames": frames, "truth": [truth], "states": states}


def score(results: dict[str, list], home: np.ndarray) -> dict[str, object]:
    frames, truth, states = results["frames"], results["truth"][0], results["states"]
    span = frames[-1][0] - frames[0][0] if len(frames) > 1 else float("nan")
    est_span = states[-1][0] - states[0][0] if len(states) > 1 else float("nan")
    latency = np.array([(arrival - s.stamp) * 1000 for arrival, s in states if s.stamp is not None])
    scored = [(np.array(s.position, float), truth[s.seq] - home) for _, s in states if s.seq in truth]
    est = np.array([e for e, _ in scored])
    true = np.array([t for _, t in scored])
    errors = []
    for i in range(est.shape[1]):
        ok = np.isfinite(est[:, i])
        if ok.sum() < 2:  # never estimated in this run: no truth to match it to
            errors.append(np.full(len(est), np.nan))
            continue
        corr = [
            abs(np.corrcoef(est[ok, i], true[ok, j])[0, 1]) if np.ptp(true[ok, j]) > 0 else 0
            for j in range(true.shape[1])
        ]
        j = int(np.argmax(corr))
        sign = 1.0 if np.dot(est[ok, i], true[ok, j]) >= 0 else -1.0
        errors.append(np.abs(sign * est[:, i] - true[:, j]))
    err = np.degrees(np.array(errors).T)
    return {
        "live_frame_sets_per_s": (len(frames) - 1) / span,
        "estimates_per_s": (len(states) - 1) / est_span,
        "latency_ms_p50": float(np.median(latency)),
        "latency_ms_p95": float(np.percentile(latency, 95)),
        "joint_error_deg_median": float(np.nanmedian(err)),
        "joint_error_deg_p95": float(np.nanpercentile(err, 95)),
        "not_estimated_share": float(np.isnan(err).mean()),
        "not_estimated_share_per_joint": np.round(np.isnan(err).mean(0), 3).tolist(),
        "anchored_estimates": sum(s.anchored for _, s in states),
        "estimates": len(states),
    }


if __name__ == "__main__":
    main()

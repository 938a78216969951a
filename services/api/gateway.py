"""The gateway's core, no HTTP in it: the current model (swapped atomically; a request keeps the model it
started with) and joint estimates from 3D keypoints of the model's keypoints."""

from __future__ import annotations

import math
import threading
import time
from dataclasses import dataclass

import numpy as np

from services.structure.estimator import estimate
from services.structure.model import Model
from shared.messages import JointState


class GatewayError(ValueError):
    """A request the model cannot answer; the message names the problem (an HTTP 422)."""


class ModelHolder:
    def __init__(self, model: Model | None = None) -> None:
        self._model = model
        self._lock = threading.Lock()

    def get(self) -> Model | None:
        with self._lock:
            return self._model

    def swap(self, model: Model) -> None:
        with self._lock:
            self._model = model


@dataclass(frozen=True)
class KeypointObservation:
    """3D keypoints of the model's N keypoints: ``points`` (N, 3) world metres, ``seen`` (N,) bool."""

    points: np.ndarray
    seen: np.ndarray

    @classmethod
    def parse(cls, rows: list[list[float] | None], model: Model) -> KeypointObservation:
        n = len(model.kinematics.X)
        if len(rows) != n:
            raise GatewayError(f"expected {n} keypoints (the model's), got {len(rows)}")
        pts = np.full((n, 3), np.nan)
        for i, row in enumerate(rows):
            if row is None:
                continue
            if len(row) != 3:
                raise GatewayError(f"keypoint {i}: expected [x, y, z], got {len(row)} numbers")
            if not all(math.isfinite(v) for v in row):
                raise GatewayError(f"keypoint {i}: coordinates must be finite numbers")
            pts[i] = row
        return cls(pts, np.isfinite(pts).all(1))


def estimate_keypoints(model: Model, obs: KeypointObservation) -> JointState:
    t = time.perf_counter()
    est = estimate(model.kinematics, obs.points, obs.seen)
    return JointState(
        model_version=model.version,
        name=model.joint_names,
        position=[float(v) for v in est.positions],
        type=model.joint_types,
        residual_mm=est.residual_mm,
        latency_ms=(time.perf_counter() - t) * 1000,
        bodies_seen=est.bodies_seen,
        bodies_missing=est.bodies_missing,
    )

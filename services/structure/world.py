"""The world and the bodies that stand still in it: the learner's base."""

from __future__ import annotations

import numpy as np

from services.structure import diagnostics as dg
from services.structure.joints import Body, analyse_pair, turn
from services.structure.rigid import BodyPoses


def stationary_body(world: Body, body: Body, frames: int, fit_tolerance: float, min_turn: float) -> bool:
    """A body is stationary when it does not move relative to the world: the joint analysis finds it rigid, or
    its keypoints move, as a set, no more than twice their own scatter about its poses and it turns by less
    than ``min_turn`` radians (far, noisy bodies; a small body turning about an axis through it moves its
    keypoints little, but it turns)."""
    fit = analyse_pair(-1, 0, world, body, frames, fit_tolerance)
    still = fit.residuals.get("rigid", np.inf) <= 2 * float(np.median(body.poses.residual))
    return fit.type == "rigid" or (still and turn(world, body) < min_turn)


def fixed(body: Body) -> Body:
    """The body with identity poses in every frame (its keypoints' scatter kept as the residual)."""
    T = len(body.poses.valid)
    eye = np.broadcast_to(np.eye(3), (T, 3, 3)).copy()
    p = body.poses
    return Body(body.X, BodyPoses(eye, np.zeros((T, 3)), np.ones(T, bool), p.residual, p.inliers))


def world_body(T: int) -> Body:
    """The world as a body of ``T`` frames: three points, identity poses."""
    eye = np.broadcast_to(np.eye(3), (T, 3, 3)).copy()
    poses = BodyPoses(eye, np.zeros((T, 3)), np.ones(T, bool), np.zeros(T), np.ones((T, 1), bool))
    return Body(np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]]), poses)


def with_base(
    bodies: list[Body], members: list[np.ndarray], frames: int, fit_tolerance: float, min_turn: float
) -> tuple[list[Body], list[np.ndarray], list[bool], list[dg.Diagnostic]]:
    """The bodies, their members and which of them stand still (:func:`stationary_body`). Where none does (no
    keypoint of the still scene was tracked: a floor without texture, a mechanism hung in the air) the world,
    whose poses the calibrated cameras fix, joins them as a stationary body without keypoints, for the chain to
    hang from, and a ``world_base`` diagnostic says so."""
    world = world_body(frames)
    stationary = [stationary_body(world, body, frames, fit_tolerance, min_turn) for body in bodies]
    if any(stationary) or not bodies:
        return bodies, members, stationary, []
    return [*bodies, world], [*members, np.zeros(0, int)], [*stationary, True], [dg.world_base(len(bodies))]

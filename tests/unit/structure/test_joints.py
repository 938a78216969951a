"""Joint fits between two posed bodies: what a turn that moves no point counts for."""

import numpy as np
from scipy.spatial.transform import Rotation

from services.structure.joints import Body, analyse_pair
from services.structure.rigid import BodyPoses

T = 150


def _body(R: np.ndarray, t: np.ndarray, X: np.ndarray) -> Body:
    return Body(X, BodyPoses(R, t, np.ones(T, bool), np.full(T, 5e-4), np.ones((T, len(X)), bool)))


def _still(rng: np.random.Generator) -> Body:
    return _body(np.broadcast_to(np.eye(3), (T, 3, 3)).copy(), np.zeros((T, 3)), rng.normal(0, 0.2, (80, 3)))


def _turned_about_own_axis(X: np.ndarray, angles: np.ndarray, shift: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Poses turning ``X`` by ``angles`` (T,) about the vertical through its centroid, then moving it by
    ``shift`` (T, 3)."""
    c = X.mean(0)
    R = Rotation.from_rotvec(np.outer(angles, [0.0, 0.0, 1.0])).as_matrix()
    return R, c - R @ c + shift


def _rod(rng: np.random.Generator, radius: float, length: float, n: int = 170) -> np.ndarray:
    phi, z = rng.uniform(0, 2 * np.pi, n), rng.uniform(-length / 2, length / 2, n)
    return np.stack([0.5 + radius * np.cos(phi), 0.1 + radius * np.sin(phi), 0.4 + z], 1)


def test_a_quill_whose_poses_turn_about_its_own_axis_still_slides():
    """The zoo's SCARA, seed 1: its quill (a 12 mm cylinder, 30 cm long) slides 2.4 cm RMS through the outer arm;
    its poses turn about its own axis by about 0.06 rad RMS from tracking errors that slide round the cylinder
    together (1 mm at its surface, near the slack). That turn moved no point beyond what no joint is claimed for,
    and it counted as a rotational freedom: prismatic was ruled out, the quill and the tool on it unconnected."""
    rng = np.random.default_rng(1)
    X = _rod(rng, 0.012, 0.30)
    slide = 0.024 * np.sqrt(2) * np.sin(np.linspace(0, 6 * np.pi, T))
    R, t = _turned_about_own_axis(X, rng.normal(0, 0.06, T), np.outer(slide, [0.0, 0.0, 1.0]))
    fit = analyse_pair(0, 1, _still(rng), _body(R, t, X), T)
    assert fit.rot_dof == 0
    assert fit.type == "prismatic"
    assert np.degrees(np.arccos(abs(fit.axis[2]))) < 2.0


def test_a_bar_turned_about_its_axis_by_a_few_tenths_is_still_revolute():
    """A 9 cm tool turned 0.2 rad RMS about the vertical through its middle (the SCARA's tool on its quill):
    its ends move centimetres, far beyond the slack, so the turn counts and the joint is revolute."""
    rng = np.random.default_rng(2)
    X = np.stack([rng.uniform(-0.045, 0.045, 60), rng.uniform(-0.01, 0.01, 60), rng.uniform(-0.01, 0.01, 60)], 1)
    X += [0.5, 0.1, 0.2]
    R, t = _turned_about_own_axis(X, 0.2 * np.sqrt(2) * np.sin(np.linspace(0, 5 * np.pi, T)), np.zeros((T, 3)))
    fit = analyse_pair(0, 1, _still(rng), _body(R, t, X), T)
    assert fit.rot_dof == 1
    assert fit.type == "revolute"

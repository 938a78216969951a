"""Generated textures are the mechanism's, not the recording's: two recordings of one MJCF with different seeds
show it with the same texture (a model learned from one follows its keypoints in the other), and two MJCFs get
different ones."""

import numpy as np

from services.sim.scene import zoo_mjcf
from services.sim.simulator import SimConfig, Simulation


def textures(name: str, seed: int) -> np.ndarray:
    sim = Simulation.prepare(SimConfig(mjcf=zoo_mjcf(name), frames=4, seed=seed, width=64, height=48))
    return sim.scene.model.tex_data.copy()


def test_a_mechanism_looks_the_same_in_every_recording():
    first = textures("planar2r", 1)
    assert len(first) > 0
    np.testing.assert_array_equal(first, textures("planar2r", 2))


def test_two_mechanisms_look_different():
    a, b = textures("planar2r", 1), textures("tiny", 1)
    assert a.shape != b.shape or not np.array_equal(a, b)

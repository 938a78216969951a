"""Excitations of any valid MJCF: contacts present at home and between a parent and its child are excused, no
trajectory creates a new one, and a mechanism that cannot move without one is refused with the pair named. No
rendering."""

import itertools

import mujoco
import numpy as np
import pytest

from services.sim import trajectories
from services.sim.scene import Scene, build_scene, zoo_mjcf, zoo_names
from services.sim.simulator import SimConfig, Simulation


def _scene(name: str | None) -> Scene:
    return build_scene(None if name is None else zoo_mjcf(name), None, texture=False, rng=np.random.default_rng(0))


def _contact_pairs(scene: Scene, q: np.ndarray) -> set[tuple[str, str]]:
    scene.set_qpos(q)
    return {tuple(sorted(pair)) for pair in scene.penetrating_contacts()}


def test_a_gantry_whose_bridge_rests_on_its_rails_records():
    scene = _scene("gantry")
    assert ("bridge", "frame") in _contact_pairs(scene, scene.home)  # the end trucks sit 2 mm into the rails
    sim = Simulation.prepare(SimConfig(mjcf=zoo_mjcf("gantry"), frames=60, seed=3, width=160, height=120))
    bridge = [j.name for j in sim.scene.joints].index("bridge_x")
    assert np.ptp(sim.qpos[:, bridge]) > 0.2  # metres of travel along the rails, still resting on them
    for q in sim.qpos[::5]:
        assert ("bridge", "frame") in _contact_pairs(scene, q)


@pytest.mark.parametrize("name", [None, *zoo_names()])
def test_the_excitation_creates_no_new_contact(name):
    scene = _scene(name)
    excused = trajectories.excused_pairs(scene)
    q = trajectories.generate(scene, trajectories.TrajectorySpec("multisine"), 80, np.random.default_rng(5))
    assert np.ptp(q, axis=0).min() > 0.0  # every joint moves
    for qk in q:
        assert _contact_pairs(scene, qk) <= excused


def test_excused_pairs_are_home_contacts_and_parent_child_pairs_but_not_the_floor():
    scene = _scene("planar2r")
    # link1's hub sits in the pedestal at home; link1 and link2 are parent and child; the floor belongs to the
    # world body, whose contacts are never excused as a parent's
    assert trajectories.excused_pairs(scene) == {("link1", "pedestal"), ("link1", "link2")}


def test_the_ur5_has_nothing_to_excuse_but_its_parent_child_pairs():
    scene = _scene(None)
    assert _contact_pairs(scene, scene.home) == set()
    chain = ["base", "shoulder_link", "upper_arm_link", "forearm_link", "wrist_1_link", "wrist_2_link", "wrist_3_link"]
    assert trajectories.excused_pairs(scene) == {tuple(sorted(p)) for p in itertools.pairwise(chain)}


JAMMED = """<mujoco><compiler angle='radian'/><worldbody>
  <geom name='floor' type='plane' size='2 2 .1'/>
  <body name='post'><geom type='cylinder' size='.05 .25' pos='0 0 .25'/>
    <body name='arm' pos='0 0 .55'><joint name='swing' axis='0 0 1' range='-1 1'/>
      <geom name='bar' type='box' size='.5 .02 .02' pos='.5 0 0'/></body></body>
  <body name='jaws'><geom name='jaw_a' type='box' size='.05 .05 .1' pos='.9 .075 .55'/>
    <geom name='jaw_b' type='box' size='.05 .05 .1' pos='.9 -.075 .55'/></body>
  </worldbody></mujoco>"""


def test_a_mechanism_that_cannot_move_without_a_new_contact_is_refused_naming_the_pair():
    # the bar's end sits between two jaws with 5 mm of play on each side: any swing beyond 0.3 deg hits a jaw
    scene = Scene(mujoco.MjSpec.from_string(JAMMED))
    assert _contact_pairs(scene, scene.home) == set()
    with pytest.raises(trajectories.TrajectoryError) as err:
        trajectories.generate(scene, trajectories.TrajectorySpec("single", "swing"), 40, np.random.default_rng(0))
    message = str(err.value)
    assert "'arm' and 'jaws'" in message or "'jaws' and 'arm'" in message
    assert "'bar'" in message and "swing" in message and "<contact><exclude" in message


def test_the_refusal_goes_once_the_pair_is_excluded():
    xml = JAMMED.replace("</worldbody>", "</worldbody><contact><exclude body1='arm' body2='jaws'/></contact>")
    scene = Scene(mujoco.MjSpec.from_string(xml))
    q = trajectories.generate(scene, trajectories.TrajectorySpec("single", "swing"), 40, np.random.default_rng(0))
    assert np.ptp(q) > 1.0  # the full excursion: nothing else is in the way


def test_plain_colour_materials_get_generated_textures_unless_texture_is_off():
    textured = build_scene(zoo_mjcf("arm7"), None, texture=True, rng=np.random.default_rng(0))
    m = textured.model
    shown = [g for g in range(m.ngeom) if m.geom_group[g] < 3]
    assert all(m.mat_texid[m.geom_matid[g]].max() >= 0 for g in shown)  # every rendered geom has a texture
    plain = build_scene(zoo_mjcf("arm7"), None, texture=False, rng=np.random.default_rng(0)).model
    assert all(plain.mat_texid[plain.geom_matid[g]].max() < 0 for g in shown)  # the MJCF's own plain colours
    # geoms whose material has a texture keep it
    gantry = build_scene(zoo_mjcf("gantry"), None, texture=True, rng=np.random.default_rng(0)).model
    assert gantry.material(gantry.geom_matid[gantry.geom("rail_l").id]).name == "steel"

"""What of a scene the cameras can see, and what obik cannot learn as it is written, told before a recording:
links without a visible geom, links the rig's images show small or far, and bodies moved by more than one joint
of their own.

A geom is visible where it is in a group MuJoCo renders by default (0-2; Menagerie's visual geoms are group 2)
and not transparent (its own rgba where it has no material or sets one, else its material's: MuJoCo's rule).
Sites are never rendered (:class:`services.sim.render.RigRenderer`): a real camera sees no site.
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np

VISIBLE_GROUP = 2  # geom groups 0-2 are rendered by default
DEFAULT_RGBA = np.array([0.5, 0.5, 0.5, 1.0], np.float32)  # a geom's rgba unless given
# pixels of a link in the view that shows it most, below which it is reported as small. The zoo at home, 640x480:
# the tree's fingers 322-341 and the gantry's tool 581 (learned in 0 and 3 of 5 seeds), the UR5's wrist 2 1358
# and the SCARA's tool 1390 (10 of 10, 4 of 5); at 1280x960 the gantry's tool 2292 (5 of 5).
SMALL_LINK_PX = 1000


def visible_geoms(model: mujoco.MjModel) -> np.ndarray:
    """(ngeom,) bool: the geoms the rig's cameras render."""
    m = model
    own = (m.geom_matid < 0) | (m.geom_rgba != DEFAULT_RGBA).any(1)  # a geom's own rgba overrides its material's
    material_alpha = m.mat_rgba[np.maximum(m.geom_matid, 0), 3] if m.nmat else np.ones(m.ngeom)
    return (m.geom_group <= VISIBLE_GROUP) & (np.where(own, m.geom_rgba[:, 3], material_alpha) > 0)


def unseen_links(model: mujoco.MjModel, links: list[str], jointed: set[int], names: list[str]) -> dict[str, bool]:
    """The links (bodies in ``jointed``, named ``names``) with no visible geom (a tool frame that is a site, a
    virtual body between two hinges), each with whether a link it carries is seen; ``links``: each body's link."""
    shown = model.geom_bodyid[visible_geoms(model)]
    seen = {links[b] for b in shown}
    below_seen = {names[a] for b in shown for a in _ancestors(model, int(b))}
    return {name: name in below_seen for name in sorted({names[b] for b in jointed} - seen)}


@dataclass(frozen=True)
class LinkView:
    """A link in the view that shows the most of it: its pixels there, and their median depth (metres; NaN
    where no camera sees it)."""

    pixels: int
    depth: float


def link_views(body: np.ndarray, depth: np.ndarray, links: list[str]) -> dict[str, LinkView]:
    """Per moving link (every link but ``links[0]``, the world's), its :class:`LinkView`: ``body`` (C, H, W) the
    rendered body id of each pixel (-1 background), ``depth`` (C, H, W) metres, ``links`` each body's link."""
    names = list(dict.fromkeys(links))
    of_body = np.array([names.index(name) for name in links])
    link = [np.where(v >= 0, of_body[np.maximum(v, 0)], -1) for v in body]
    counts = np.stack([np.bincount(v[v >= 0], minlength=len(names)) for v in link])  # (C, links)
    best = counts.argmax(0)
    out = {}
    for i, name in enumerate(names):
        if name == links[0]:
            continue
        seen = link[best[i]] == i
        out[name] = LinkView(int(counts[best[i], i]), float(np.median(depth[best[i]][seen])) if seen.any() else np.nan)
    return out


def multi_joint_bodies(joints: list[tuple[str, str]]) -> dict[str, list[str]]:
    """The bodies moved by two or more of ``joints`` ((name, child body)) of their own, with those joints' names
    (a planar base on two slides and a hinge, a universal joint written as two hinges): obik learns one joint
    between two links, these move with more freedom."""
    by_body: dict[str, list[str]] = {}
    for name, body in joints:
        by_body.setdefault(body, []).append(name)
    return {body: names for body, names in by_body.items() if len(names) > 1}


def _ancestors(model: mujoco.MjModel, body: int) -> list[int]:
    """The bodies above ``body``, its parent first, the world last."""
    out = []
    while body != 0:
        body = int(model.body_parentid[body])
        out.append(body)
    return out

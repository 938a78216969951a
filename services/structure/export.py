"""A learned model in the formats robot tools load: URDF (ROS; urdf_parser_py builds it) and MJCF (MuJoCo's MjSpec
builds it), from the model alone.

One link per chain body, named ``body_<id>`` as in ``model.json``; ``body_0``, the stationary base, is fixed to the
world (the cameras' frame). Every link frame keeps the world's orientation at the reference configuration, so a
learned axis is the same vector in every link frame; its origin is the point of a revolute joint's axis nearest
the body's keypoints (a prismatic joint's child: the keypoints' centroid). A joint value is the model's, 0 at the
reference configuration, and its limits are the range seen in learning. Geometry is the convex hull of each body's
keypoints (outliers trimmed); inertials are placeholders: the hull's, at a uniform 1000 kg/m^3. Bodies the chain
does not reach are left out (``Export.left_out``)."""

from __future__ import annotations

import colorsys
from dataclasses import dataclass
from typing import Any

import numpy as np

from services.structure.model_codec import Model

DENSITY = 1000.0  # kg/m^3, placeholder
MIN_MASS = 1e-3  # kg: a placeholder for a link too thin to have a hull volume
TRIM = 4.0  # keypoints farther from their body's median point than TRIM x the median such distance are left out
UNKNOWN = 0.0  # URDF joint effort and velocity limits: not observed


class ExportError(ValueError):
    """A model that cannot be exported; the message says why."""


class NotInstalled(ExportError):
    """A format whose library is not installed here."""


@dataclass(frozen=True)
class Hull:
    vertices: np.ndarray  # (V, 3) in the link frame
    faces: np.ndarray  # (F, 3) int
    volume: float
    centroid: np.ndarray  # (3,) link frame


@dataclass(frozen=True)
class Link:
    name: str
    body: int
    origin: np.ndarray  # (3,) world position of the link frame at the reference configuration
    hull: Hull | None  # None: fewer than 4 keypoints, nothing to draw
    rgba: tuple[float, float, float, float]

    def inertial(self) -> tuple[float, np.ndarray, np.ndarray]:
        """Placeholder mass (kg), centre of mass (3,) and diagonal inertia (3,) in the link frame."""
        if self.hull is None or self.hull.volume <= 0:
            return MIN_MASS, np.zeros(3), np.full(3, 1e-6)
        mass = max(DENSITY * self.hull.volume, MIN_MASS)
        extent = np.ptp(self.hull.vertices, axis=0)
        inertia = mass / 12.0 * (np.sum(extent**2) - extent**2)  # the hull's bounding box
        return mass, self.hull.centroid, np.maximum(inertia, 1e-9)


@dataclass(frozen=True)
class Joint:
    name: str
    type: str  # revolute | prismatic
    parent: Link
    child: Link
    axis: np.ndarray  # (3,) unit, link frames = world orientation
    range: tuple[float, float]


@dataclass(frozen=True)
class Export:
    name: str
    links: list[Link]  # chain order, the base first
    joints: list[Joint]  # chain order
    left_out: list[int]  # body ids the chain does not reach


def _hull(points: np.ndarray) -> Hull | None:
    import trimesh

    points = points[np.isfinite(points).all(1)]
    if len(points) >= 4:
        centre = np.median(points, axis=0)
        d = np.linalg.norm(points - centre, axis=1)
        points = points[d <= TRIM * max(float(np.median(d)), 1e-6)]
    if len(points) < 4:
        return None
    mesh = trimesh.convex.convex_hull(points, qhull_options="QJ Pp")  # joggled: flat keypoint sets get a thin hull
    return Hull(
        np.asarray(mesh.vertices, float), np.asarray(mesh.faces, int), float(mesh.volume), np.asarray(mesh.centroid)
    )


def body_colour(k: int) -> tuple[float, float, float, float]:
    r, g, b = colorsys.hsv_to_rgb((0.1 + 0.618034 * k) % 1.0, 0.55, 0.85)
    return (round(r, 3), round(g, 3), round(b, 3), 1.0)


def export(model: Model) -> Export:
    """The chain of ``model`` as links and joints."""
    kin, doc = model.kinematics, model.doc
    by_child = {j["child"]: j for j in doc["joints"]}
    links: dict[int, Link] = {}
    joints = []
    for b in doc["chain"]:
        X = kin.X[kin.body == b]
        j = by_child.get(b)
        centre = np.median(X, axis=0) if len(X) else np.zeros(3)
        if j is None:
            origin = np.zeros(3)
        elif j["type"] == "revolute":
            a, p = np.asarray(j["axis"], float), np.asarray(j["point"], float)
            origin = p + a * float(a @ (centre - p))
        else:
            origin = centre
        links[b] = link = Link(f"body_{b}", b, origin, _hull(X - origin), body_colour(b))
        if j is not None:
            if j["parent"] not in links:
                raise ExportError(
                    f"joint {j['name']}: its parent body {j['parent']} comes after its child in the chain"
                )
            lo, hi = j["range"]
            joints.append(Joint(j["name"], j["type"], links[j["parent"]], link, np.asarray(j["axis"], float), (lo, hi)))
    if not links:
        raise ExportError("the model has no chain to export")
    left_out = [int(b["id"]) for b in doc["bodies"] if b["id"] not in links]
    return Export(f"obik_{model.version}", list(links.values()), joints, left_out)


def stl(hull: Hull) -> bytes:
    """A binary STL of the hull."""
    import trimesh

    return bytes(trimesh.exchange.stl.export_stl(trimesh.Trimesh(hull.vertices, hull.faces, process=False)))


def mesh_name(link: Link, prefix: str = "") -> str:
    return f"{prefix}{link.name}.stl"


def meshes(ex: Export, prefix: str = "") -> dict[str, bytes]:
    """The URDF's mesh files by name (:func:`mesh_name`)."""
    return {mesh_name(link, prefix): stl(link.hull) for link in ex.links if link.hull is not None}


def to_urdf(ex: Export, prefix: str = "") -> str:
    """The URDF document; its meshes are files beside it (:func:`meshes`), named by :func:`mesh_name`: where ROS
    tools and MuJoCo's URDF loader (which keeps collision geometry only) both find them."""
    from xml.etree import ElementTree as ET

    from urdf_parser_py import urdf

    robot = urdf.Robot(name=ex.name)
    for link in ex.links:
        mass, com, inertia = link.inertial()
        geometry = [] if link.hull is None else [urdf.Mesh(filename=mesh_name(link, prefix))]
        robot.add_link(
            urdf.Link(
                name=link.name,
                visual=urdf.Visual(
                    geometry=geometry[0],
                    material=urdf.Material(name=f"{link.name}_colour", color=urdf.Color(list(link.rgba))),
                )
                if geometry
                else None,
                collision=urdf.Collision(geometry=geometry[0]) if geometry else None,
                inertial=urdf.Inertial(
                    mass=mass,
                    inertia=urdf.Inertia(ixx=inertia[0], iyy=inertia[1], izz=inertia[2]),
                    origin=urdf.Pose(xyz=com.tolist(), rpy=[0.0, 0.0, 0.0]),
                ),
            )
        )
    for j in ex.joints:
        robot.add_joint(
            urdf.Joint(
                name=j.name,
                parent=j.parent.name,
                child=j.child.name,
                joint_type=j.type,
                axis=j.axis.tolist(),
                origin=urdf.Pose(xyz=(j.child.origin - j.parent.origin).tolist(), rpy=[0.0, 0.0, 0.0]),
                limit=urdf.JointLimit(lower=j.range[0], upper=j.range[1], effort=UNKNOWN, velocity=UNKNOWN),
            )
        )
    root = robot.to_xml()
    root.insert(0, ET.Comment(f" {_note(ex)} "))
    ET.indent(root)
    return ET.tostring(root, encoding="unicode", xml_declaration=True) + "\n"


def to_mjcf(ex: Export) -> str:
    """The MJCF document, meshes inline: bodies nested along the chain, hinge and slide joints limited to the
    range seen in learning, visual-only geoms (no collisions), placeholder inertials. Needs ``mujoco``."""
    try:
        import mujoco
    except ImportError as exc:  # the api extra without the sim extra
        raise NotInstalled("MJCF export needs MuJoCo: install obik[sim]") from exc
    spec = mujoco.MjSpec()
    spec.modelname = ex.name
    spec.compiler.degree = False
    spec.comment = _note(ex)
    kinds = {"revolute": mujoco.mjtJoint.mjJNT_HINGE, "prismatic": mujoco.mjtJoint.mjJNT_SLIDE}
    parent_of = {j.child.body: j for j in ex.joints}
    bodies: dict[int, Any] = {}
    for link in ex.links:
        j = parent_of.get(link.body)
        parent = spec.worldbody if j is None else bodies[j.parent.body]
        at = link.origin if j is None else link.origin - j.parent.origin
        body = parent.add_body(name=link.name, pos=at.tolist())
        bodies[link.body] = body
        if j is not None:
            body.add_joint(
                name=j.name,
                type=kinds[j.type],
                axis=j.axis.tolist(),
                range=list(j.range),
                limited=mujoco.mjtLimited.mjLIMITED_TRUE,
            )
        mass, com, inertia = link.inertial()
        body.mass, body.ipos, body.inertia, body.explicitinertial = mass, com.tolist(), inertia.tolist(), True
        if link.hull is not None:
            spec.add_mesh(
                name=f"{link.name}_hull",
                uservert=link.hull.vertices.ravel().tolist(),
                userface=link.hull.faces.ravel().tolist(),
            )
            body.add_geom(
                name=f"{link.name}_hull",
                type=mujoco.mjtGeom.mjGEOM_MESH,
                meshname=f"{link.name}_hull",
                rgba=list(link.rgba),
                contype=0,
                conaffinity=0,
                mass=0.0,
            )
    try:
        spec.compile()
    except ValueError as exc:
        raise ExportError(f"MuJoCo refuses the exported model: {str(exc).splitlines()[0]}") from exc
    return str(spec.to_xml())


def _note(ex: Export) -> str:
    left = f"; bodies {ex.left_out} are not connected to the chain and left out" if ex.left_out else ""
    return (
        f"exported by obik from model {ex.name.removeprefix('obik_')}: link frames world-aligned at the reference "
        f"configuration, joint limits the range seen in learning, inertials placeholders "
        f"({DENSITY:g} kg/m^3 over each keypoint hull){left}"
    )

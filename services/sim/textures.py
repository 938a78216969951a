"""Generated textures for the geoms of a scene that have none: a random-dot texture per geom, so that every body
shows corners a tracker can follow.

The dots are one size across the whole mechanism, ``DOTS_ACROSS`` of its extent at home, so a small link shows
as many dots per pixel as a large one: a texture stretched over each face (MuJoCo's mapping of a cube texture
onto a box) is sub-pixel speckle on a small face and blobs on a large one. MuJoCo maps a texture onto a round
primitive, or onto a mesh without texture coordinates (STL files have none; most published arms are meshes), by
projecting it from the centre, which streaks it along every surface that runs towards the centre: corners there
are lines, which trackers slide along. So primitives become meshes (:mod:`services.sim.shapes`; the same surface,
and collisions with its convex hull, which is the primitive's), and meshes get texture coordinates, face by face,
by projecting each face on the coordinate plane its normal is most aligned with (a box projection; vertices on
the edges between differently projected faces are split). The pattern repeats every ``TEXTURE_DOTS`` dots.
"""

from __future__ import annotations

import mujoco
import numpy as np
from scipy.spatial.transform import Rotation

from services.sim.shapes import MESHABLE, primitive_mesh

PLANE_AXES = np.array([[1, 2], [0, 2], [0, 1]])  # the coordinates kept when projecting along x, y, z
DOTS_ACROSS = 250  # dots across the diagonal of the mechanism's box at home: a few pixels each in the default rig
TEXTURE_DOTS = 64  # texels (dots) across one generated texture of a mesh: its pattern repeats this often
DOT_CONTRAST = 0.45  # how far a dot's colour is from its ground's, in each channel
GREY_WEIGHTS = np.array([0.299, 0.587, 0.114])  # RGB to grey, as OpenCV converts
PLANE_TEXELS, PLANE_REPEAT = 20, 30  # a floor's texture, and how often it repeats across the plane


def dot_size(model: mujoco.MjModel) -> float:
    """Metres across one dot: ``DOTS_ACROSS`` of the diagonal of the box around the geoms that move (all but
    planes where nothing moves), at the model's reference configuration."""
    data = mujoco.MjData(model)
    mujoco.mj_kinematics(model, data)
    solid = model.geom_type != mujoco.mjtGeom.mjGEOM_PLANE
    moving = solid & (model.body_weldid[model.geom_bodyid] != 0)
    ids = np.flatnonzero(moving if moving.any() else solid)
    if not len(ids):
        return 0.01
    reach = data.geom_xpos[ids] + np.stack([-1, 1])[:, None, None] * model.geom_rbound[ids, None]
    return max(float(np.linalg.norm(np.ptp(reach.reshape(-1, 3), 0))) / DOTS_ACROSS, 1e-5)


def mesh_primitives(spec: mujoco.MjSpec, geoms: list[mujoco.MjsGeom], model: mujoco.MjModel, dot: float) -> None:
    """Make the primitive ``geoms`` of ``spec`` (compiled as ``model``) mesh geoms of the same surface and place
    (sizes as compiled, ``fromto`` resolved), each with a user mesh of its own, box-projected with dots ``dot``
    metres across (:func:`box_projection`)."""
    for geom in geoms:
        k = geom.id
        vertices, faces = primitive_mesh(mujoco.mjtGeom(model.geom_type[k]), model.geom_size[k])
        vertices, faces, uv = box_projection(vertices, faces, TEXTURE_DOTS * dot)
        mesh = spec.add_mesh(name=f"obik_mesh_{k}")
        mesh.uservert, mesh.userface = vertices.ravel().tolist(), faces.ravel().tolist()
        mesh.usertexcoord = uv.ravel().tolist()
        geom.type, geom.meshname = mujoco.mjtGeom.mjGEOM_MESH, mesh.name
        _resolve_fromto(geom)


def _resolve_fromto(geom: mujoco.MjsGeom) -> None:
    """A ``fromto`` geom placed by ``pos`` and ``quat`` instead (a mesh geom has no ``fromto``): the segment's
    middle, and the compiler's rotation of z along it, in what the geom is written in, its body or a
    ``<frame>`` (the compiled pose is its body's, which a frame would apply a second time). Other geoms keep the
    place they are written at."""
    fromto = np.array(geom.fromto, np.float64)  # a copy: the spec's array is a view of the geom
    if not np.isfinite(fromto).all():
        return
    quat = np.zeros(4)
    mujoco.mju_quatZ2Vec(quat, fromto[:3] - fromto[3:])  # as the compiler turns it: z towards "from"
    geom.fromto = [np.nan] * 6
    geom.pos, geom.quat = ((fromto[:3] + fromto[3:]) / 2).tolist(), quat.tolist()


def add_texture_coordinates(spec: mujoco.MjSpec, names: set[str], dot: float, model: mujoco.MjModel) -> None:
    """Texture coordinates for the meshes ``names`` of ``spec`` (compiled as ``model``) that have none: each such
    mesh becomes a user mesh with its compiled vertices (scaled, in its own frame) and faces, and a box
    projection per face with dots ``dot`` metres across."""
    for k in range(model.nmesh):
        name = model.mesh(k).name
        if name not in names or model.mesh_texcoordnum[k] > 0:
            continue
        a, n = model.mesh_vertadr[k], model.mesh_vertnum[k]
        fa, fn = model.mesh_faceadr[k], model.mesh_facenum[k]
        R = Rotation.from_quat(model.mesh_quat[k], scalar_first=True).as_matrix()
        vertices = model.mesh_vert[a : a + n].astype(np.float64) @ R.T + model.mesh_pos[k]  # undo the centring
        faces = model.mesh_face[fa : fa + fn]
        vertices, faces, uv = box_projection(vertices, faces, TEXTURE_DOTS * dot)
        mesh = spec.mesh(name)
        mesh.file, mesh.scale = "", [1.0, 1.0, 1.0]
        mesh.uservert = vertices.ravel().tolist()
        mesh.userface = faces.ravel().tolist()
        mesh.usertexcoord = uv.ravel().tolist()


def box_projection(vertices: np.ndarray, faces: np.ndarray, period: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A mesh of ``vertices`` (V, 3) and ``faces`` (F, 3) with texture coordinates: each face projected along the
    axis its normal is most aligned with, one unit of texture every ``period`` metres. A vertex whose faces take
    different axes (on an edge, or where the surface turns through 45 deg) is split, one copy per axis. Returns
    the vertices (V', 3), faces (F, 3) and texture coordinates (V', 2)."""
    tri = vertices[faces]
    normal = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    axis = np.argmax(np.abs(normal), 1)
    copies, split = np.unique((faces * 3 + axis[:, None]).ravel(), return_inverse=True)
    out = vertices[copies // 3]
    return out, split.reshape(faces.shape), np.take_along_axis(out, PLANE_AXES[copies % 3], 1) / period


def dot_colour(base: np.ndarray) -> np.ndarray:
    """The colour of the dots on ``base`` (3,) RGB in [0, 1]: ``DOT_CONTRAST`` darker, or lighter, in every
    channel, whichever way the base's grey level (what the tracker sees) leaves room for. Shifting each channel
    its own way (darker where it is bright, lighter where it is dark) cancels in grey: a quarter of the random
    bases had dots 0.08 from their ground there, and the zoo tree's fingers showed a grey spread of 10 levels
    against 30-40 on its arm (3 ORB corners on a finger of 322 pixels)."""
    lighter = float(base @ GREY_WEIGHTS) < 0.5
    return np.clip(base + (DOT_CONTRAST if lighter else -DOT_CONTRAST), 0.0, 1.0)


def add_generated_textures(spec: mujoco.MjSpec, rng: np.random.Generator) -> int:
    """Give every geom without a texture (no material, or a plain-colour material: rgba and no texture) a
    random-dot material of its own, of a random colour; a plain-colour material's shading (specular, shininess,
    reflectance, emission, alpha) carries over. Returns how many geoms got one. Their primitives become meshes
    and their meshes get texture coordinates first (:func:`mesh_primitives`, :func:`add_texture_coordinates`)."""
    count = 0
    plain = {m.name: m for m in spec.materials if not any(m.textures)}
    untextured = [g for g in spec.geoms if not g.material or g.material in plain]
    model = spec.compile()  # once: the sizes of the primitives and the vertices of the file meshes, as compiled
    dot = dot_size(model)
    add_texture_coordinates(spec, {g.meshname for g in untextured if g.type == mujoco.mjtGeom.mjGEOM_MESH}, dot, model)
    mesh_primitives(spec, [g for g in untextured if g.type in MESHABLE], model, dot)
    for geom in untextured:
        plane = geom.type == mujoco.mjtGeom.mjGEOM_PLANE
        flat = plane or geom.type == mujoco.mjtGeom.mjGEOM_MESH  # a height field takes a cube texture
        base = rng.uniform(0.15, 0.85, 3)
        mark = dot_colour(base)
        tex = spec.add_texture(
            name=f"obik_tex_{count}",
            type=mujoco.mjtTexture.mjTEXTURE_2D if flat else mujoco.mjtTexture.mjTEXTURE_CUBE,
            builtin=mujoco.mjtBuiltin.mjBUILTIN_FLAT,
            mark=mujoco.mjtMark.mjMARK_RANDOM,
            random=0.35,
            rgb1=base,
            markrgb=mark,
            width=PLANE_TEXELS if plane else TEXTURE_DOTS,
            height=PLANE_TEXELS if plane else TEXTURE_DOTS,
        )
        mat = spec.add_material(name=f"obik_mat_{count}")
        if geom.material:
            own = plain[geom.material]
            mat.specular, mat.shininess, mat.reflectance = own.specular, own.shininess, own.reflectance
            mat.emission, mat.rgba = own.emission, [1.0, 1.0, 1.0, own.rgba[3]]
        mat.textures[mujoco.mjtTextureRole.mjTEXROLE_RGB] = tex.name
        if plane:
            mat.texrepeat = [PLANE_REPEAT, PLANE_REPEAT]
        geom.material = mat.name
        count += 1
    return count

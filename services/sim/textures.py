"""Generated textures for the geoms of a scene that have none: a random-dot texture per geom, so that every body
shows corners a tracker can follow.

MuJoCo maps a cube texture onto a primitive face by face, but onto a mesh without texture coordinates (STL files
have none; most published arms are meshes) by projecting it from the mesh's centre, which streaks it along every
surface that runs towards the centre: corners there are lines, which trackers slide along. So meshes get texture
coordinates first, face by face, by projecting each face on the coordinate plane its normal is most aligned with
(a box projection; vertices on the edges between differently projected faces are split), in units of the mesh's middle extent: the dots are round and about as large on a mesh as on a
primitive of its size, and the pattern repeats only every MESH_PERIOD extents (a repeating pattern makes
look-alike keypoints).
"""

from __future__ import annotations

import mujoco
import numpy as np
from scipy.spatial.transform import Rotation

PLANE_AXES = np.array([[1, 2], [0, 2], [0, 1]])  # the coordinates kept when projecting along x, y, z
TEXELS = 20  # texels across a primitive's face, or across a mesh's middle extent
MESH_PERIOD = 3  # a mesh's texture repeats every this many middle extents (the dots themselves stay TEXELS across one)


def add_texture_coordinates(spec: mujoco.MjSpec, names: set[str]) -> set[str]:
    """Texture coordinates for the meshes ``names`` of ``spec`` that have none: each such mesh becomes a user
    mesh with its compiled vertices (scaled, in its own frame) and faces, and a box projection per face.
    Returns the names of the meshes mapped."""
    if not names:
        return set()
    model = spec.compile()
    mapped = set()
    for k in range(model.nmesh):
        name = model.mesh(k).name
        if name not in names or model.mesh_texcoordnum[k] > 0:
            continue
        a, n = model.mesh_vertadr[k], model.mesh_vertnum[k]
        fa, fn = model.mesh_faceadr[k], model.mesh_facenum[k]
        R = Rotation.from_quat(model.mesh_quat[k], scalar_first=True).as_matrix()
        vertices = model.mesh_vert[a : a + n].astype(np.float64) @ R.T + model.mesh_pos[k]  # undo the centring
        faces = model.mesh_face[fa : fa + fn]
        vertices, faces, uv = box_projection(vertices, faces)
        mesh = spec.mesh(name)
        mesh.file, mesh.scale = "", [1.0, 1.0, 1.0]
        mesh.uservert = vertices.ravel().tolist()
        mesh.userface = faces.ravel().tolist()
        mesh.usertexcoord = uv.ravel().tolist()
        mapped.add(name)
    return mapped


def box_projection(vertices: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A mesh of ``vertices`` (V, 3) and ``faces`` (F, 3) with texture coordinates: each face projected along the
    axis its normal is most aligned with, in units of ``MESH_PERIOD`` times the mesh's middle extent. A vertex
    whose faces take different axes (on an edge, or where the surface turns through 45 deg) is split, one copy
    per axis. Returns the vertices (V', 3), faces (F, 3) and texture coordinates (V', 2)."""
    tri = vertices[faces]
    normal = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    axis = np.argmax(np.abs(normal), 1)
    copies, split = np.unique((faces * 3 + axis[:, None]).ravel(), return_inverse=True)
    out = vertices[copies // 3]
    unit = MESH_PERIOD * max(float(np.median(np.ptp(vertices, 0))), 1e-6)
    return out, split.reshape(faces.shape), np.take_along_axis(out, PLANE_AXES[copies % 3], 1) / unit


def add_generated_textures(spec: mujoco.MjSpec, rng: np.random.Generator) -> int:
    """Give every geom without a texture (no material, or a plain-colour material: rgba and no texture) a
    random-dot material of its own, of a random colour; a plain-colour material's shading (specular, shininess,
    reflectance, emission, alpha) carries over. Returns how many geoms got one. Their meshes get texture
    coordinates first (:func:`add_texture_coordinates`)."""
    count = 0
    plain = {m.name: m for m in spec.materials if not any(m.textures)}
    untextured = [g for g in spec.geoms if not g.material or g.material in plain]
    mapped = add_texture_coordinates(spec, {g.meshname for g in untextured if g.type == mujoco.mjtGeom.mjGEOM_MESH})
    for geom in untextured:
        on_mesh = geom.type == mujoco.mjtGeom.mjGEOM_MESH and geom.meshname in mapped
        size = TEXELS * MESH_PERIOD if on_mesh else TEXELS
        base = rng.uniform(0.15, 0.85, 3)
        mark = np.where(base > 0.5, base - 0.45, base + 0.45)
        tex = spec.add_texture(
            name=f"obik_tex_{count}",
            type=mujoco.mjtTexture.mjTEXTURE_2D
            if geom.type == mujoco.mjtGeom.mjGEOM_PLANE or on_mesh
            else mujoco.mjtTexture.mjTEXTURE_CUBE,
            builtin=mujoco.mjtBuiltin.mjBUILTIN_FLAT,
            mark=mujoco.mjtMark.mjMARK_RANDOM,
            random=0.35,
            rgb1=base,
            markrgb=mark,
            width=size,  # coarse texels: blobs of a few pixels that trackers can follow, not sub-pixel speckle
            height=size,
        )
        mat = spec.add_material(name=f"obik_mat_{count}")
        if geom.material:
            own = plain[geom.material]
            mat.specular, mat.shininess, mat.reflectance = own.specular, own.shininess, own.reflectance
            mat.emission, mat.rgba = own.emission, [1.0, 1.0, 1.0, own.rgba[3]]
        mat.textures[mujoco.mjtTextureRole.mjTEXROLE_RGB] = tex.name
        if geom.type == mujoco.mjtGeom.mjGEOM_PLANE:
            mat.texrepeat = [30, 30]
        geom.material = mat.name
        count += 1
    return count

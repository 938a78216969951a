"""What a prepared simulation says before it renders: the MJCF's cameras a fitted rig replaced, joints held
still, links no camera can see, bodies with more than one joint, joints the excitation moves too little, and
links the images show small or too far for the depth noise. ``obik sim record`` prints them (beside every
joint's excitation) and the sim service sends them with its learning run's status, so ``obik demo --mjcf``
says them too."""

from __future__ import annotations

import numpy as np

from services.sim.noise import NOISY, depth_sigma
from services.sim.simulator import Simulation
from services.sim.visibility import SMALL_LINK_PX


def notes(sim: Simulation, excitation: bool = True) -> list[str]:
    """One line per thing the recording of ``sim`` will not show as learning needs it (module docstring), the
    joints moved too little where ``excitation``; the small and far links from a render of the trajectory's first
    frame."""
    scene, out = sim.scene, []
    if sim.unused_cameras:
        out.append(
            f"the MJCF's cameras ({', '.join(sim.unused_cameras)}) are not used: the rig is fitted to the mechanism "
            "(--mjcf-cameras uses them)"
        )
    if scene.held:
        out.append(f"held at their initial pose: {', '.join(scene.held)}: obik moves hinge and slide joints")
    for link, carries in scene.unseen_links.items():
        out.append(
            f"link {link} has no visible geom (a site, or geoms in hidden groups or transparent): "
            + (
                "it cannot be a body, and the joints on either side of it will be seen as one motion"
                if carries
                else "its joint moves nothing the cameras see, so it cannot be learned"
            )
        )
    for body, names in scene.multi_joint.items():
        out.append(
            f"body {body} has {len(names)} joints ({', '.join(names)}): obik learns one joint between two links, so "
            "it will report this body as moving with more freedom than one joint has"
        )
    if excitation and np.ptp(sim.qpos, axis=0).any():  # a static recording moves nothing: no joint to warn of
        out += [f"excitation: {m.describe()}" for m in sim.motions if m.weak]
    for link, view in sim.link_views().items():
        if view.pixels < SMALL_LINK_PX:
            out.append(
                f"link {link} shows at most {view.pixels} px in any camera's view (under {SMALL_LINK_PX}): it gets "
                "few keypoints and its tracks are off by a large share of its size, so it may be merged into a "
                "neighbour or left out; record at a higher --width/--height, or with cameras nearer it (--rig)"
            )
        sigma = float(depth_sigma(np.array(view.depth, np.float32), np.zeros((), np.float32)))
        if sim.config.depth_noise == "default" and sigma > NOISY:
            out.append(
                f"link {link} is {view.depth:.1f} m from the camera that shows it most: the depth noise there is "
                f"{1000 * sigma:.0f} mm (over {1000 * NOISY:.0f} mm; it grows with the square of the distance), so "
                "its keypoints may not be lifted to 3D, or too noisily to learn it; cameras nearer it (--rig), or "
                "--depth-noise none for a sensor without noise"
            )
    return out

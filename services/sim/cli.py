"""``obik sim record``: the dataset's path on stdout; on stderr how far each joint moved (radians or metres,
and pixels in the rig's images, with a warning where that is below what learning needs) and the progress."""

from __future__ import annotations

import argparse
import sys

import numpy as np

from services.errors import CliError
from services.sim.noise import NOISY, depth_sigma
from services.sim.recorder import record as record_dataset
from services.sim.simulator import SimConfig, Simulation
from services.sim.visibility import SMALL_LINK_PX
from shared.progress import Progress


def record(args: argparse.Namespace) -> int:
    config = SimConfig(
        mjcf=args.mjcf,
        rig=args.rig,
        mjcf_cameras=args.mjcf_cameras,
        trajectory=args.trajectory,
        frames=args.frames,
        seed=args.seed,
        width=args.width,
        height=args.height,
        depth_noise=args.depth_noise,
        rgb_noise=args.rgb_noise,
        shadows=args.shadows,
        reflections=args.reflections,
        texture=not args.no_texture,
    )
    try:
        sim = Simulation.prepare(config)
        if sim.unused_cameras:
            sys.stderr.write(
                f"the MJCF's cameras ({', '.join(sim.unused_cameras)}) are not used: the rig is fitted to the "
                "mechanism (--mjcf-cameras uses them)\n"
            )
        if sim.scene.held:
            sys.stderr.write(
                f"held at their initial pose: {', '.join(sim.scene.held)}: obik moves hinge and slide joints\n"
            )
        for link, carries in sim.scene.unseen_links.items():
            sys.stderr.write(
                f"link {link} has no visible geom (a site, or geoms in hidden groups or transparent): "
                + (
                    "it cannot be a body, and the joints on either side of it will be seen as one motion\n"
                    if carries
                    else "its joint moves nothing the cameras see, so it cannot be learned\n"
                )
            )
        for body, names in sim.scene.multi_joint.items():
            sys.stderr.write(
                f"body {body} has {len(names)} joints ({', '.join(names)}): obik learns one joint between two "
                "links, so it will report this body as moving with more freedom than one joint has\n"
            )
        if np.ptp(sim.qpos, axis=0).any():  # a static recording moves nothing: no joint to report
            sys.stderr.write("".join(f"excitation: {m.describe()}\n" for m in sim.motions))
        for link, view in sim.link_views().items():
            if view.pixels < SMALL_LINK_PX:
                sys.stderr.write(
                    f"link {link} shows at most {view.pixels} px in any camera's view (under {SMALL_LINK_PX}): it "
                    "gets few keypoints and its tracks are off by a large share of its size, so it may be merged "
                    "into a neighbour or left out; record at a higher --width/--height, or with cameras nearer it "
                    "(--rig)\n"
                )
            sigma = float(depth_sigma(np.array(view.depth, np.float32), np.zeros((), np.float32)))
            if config.depth_noise == "default" and sigma > NOISY:
                sys.stderr.write(
                    f"link {link} is {view.depth:.1f} m from the camera that shows it most: the depth noise there "
                    f"is {1000 * sigma:.0f} mm (over {1000 * NOISY:.0f} mm; it grows with the square of the "
                    "distance), so its keypoints may not be lifted to 3D, or too noisily to learn it; cameras "
                    "nearer it (--rig), or --depth-noise none for a sensor without noise\n"
                )
        with Progress("rendering", sys.stderr) as bar:
            try:
                out = record_dataset(sim, args.out, bar.update)
            except OSError as exc:
                raise CliError(f"cannot write the recording {args.out}: {exc.strerror or exc}") from exc
    except ValueError as exc:
        raise CliError(str(exc)) from exc
    print(out)
    return 0

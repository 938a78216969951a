"""Zenoh key expressions: every key obik uses is built here and nowhere else.

Public (see the contracts): ``obik/model``, ``obik/model/latest``, ``obik/joints``, ``obik/service/<name>``; the
model registry: ``obik/model/versions``, ``obik/model/versions/<version>``, ``obik/model/current``.
Internal (a learning run over the bus): frames, tracks, run control and run status; the live simulator's frames
and joint commands.
"""

from __future__ import annotations

SERVICE_PREFIX = "obik/service"
SERVICES_ALL = f"{SERVICE_PREFIX}/**"

MODEL = "obik/model"
MODEL_LATEST = "obik/model/latest"
JOINTS = "obik/joints"
MODEL_VERSIONS = "obik/model/versions"  # queryable: the kept versions (ModelVersions)
MODEL_VERSION_ALL = f"{MODEL_VERSIONS}/*"  # queryable: one kept version's model.json (model_version)
MODEL_CURRENT = "obik/model/current"  # queryable: make a kept version current (MakeCurrent)

SIM_FRAMES = "obik/sim/frames"
SIM_RIG = "obik/sim/rig"
SIM_CONTROL = "obik/sim/control"
SIM_LIVE = "obik/sim/live"  # live frame sets (not recorded by the tracker)
SIM_COMMAND = "obik/sim/command"  # queryable: JointCommand in, SimState or a refusal out

TRACKS = "obik/tracker/tracks"

RUN_STATUS_PREFIX = "obik/run/status"
RUN_STATUS_ALL = f"{RUN_STATUS_PREFIX}/**"


def service(name: str) -> str:
    """Liveliness key of a running service."""
    if not name or "/" in name or "*" in name:
        raise ValueError(f"invalid service name {name!r}")
    return f"{SERVICE_PREFIX}/{name}"


def service_name(key: str) -> str:
    """The service name of a liveliness key built by :func:`service`."""
    return key.removeprefix(SERVICE_PREFIX + "/")


def model_version(version: str) -> str:
    """Queryable key of one kept model version: its ``model.json``."""
    if not version or "/" in version or "*" in version:
        raise ValueError(f"invalid model version {version!r}")
    return f"{MODEL_VERSIONS}/{version}"


def run_status(service_name: str) -> str:
    """Key on which a service reports the progress and failures of learning runs."""
    return f"{RUN_STATUS_PREFIX}/{service_name}"

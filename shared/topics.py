"""Zenoh key expressions: every key obik uses is built here and nowhere else.

A stack serves one or more mechanisms, each with its own keys (:class:`Keys`). The default mechanism's are the
un-prefixed ones below (:data:`DEFAULT`); mechanism ``<m>``'s are the same under ``obik/<m>/``
(:func:`mechanism_keys`): ``obik/<m>/model``, ``obik/<m>/joints``, ``obik/<m>/sim/frames``, ...

Public (see the contracts): ``obik/model``, ``obik/model/latest``, ``obik/joints``, ``obik/service/<name>``; the
model registry: ``obik/model/versions``, ``obik/model/versions/<version>``, ``obik/model/current``.
Internal (a learning run over the bus): frames, tracks, run control and run status; the live simulator's frames
and joint commands; the estimate workers' ``obik/estimate/<worker>`` (image sets the gateway hands them).
"""

from __future__ import annotations

from dataclasses import dataclass

from shared.messages import InvalidName, check_name

ROOT = "obik"
# the first level under obik/ of the default mechanism's keys: no mechanism may take one of these names
RESERVED = frozenset({"service", "model", "joints", "sim", "tracker", "run", "estimate"})


def check_mechanism(name: object) -> str:
    """``name`` when it may name a mechanism (a name, :func:`~shared.messages.check_name`, and none of
    :data:`RESERVED`), else :class:`~shared.messages.InvalidName` saying why."""
    name = check_name("mechanism", name)
    if name in RESERVED:
        raise InvalidName(f"invalid mechanism {name!r}: {', '.join(sorted(RESERVED))} are reserved (keys obik/<name>)")
    return name


def _one_level(kind: str, name: str) -> str:
    if not name or "/" in name or "*" in name:
        raise ValueError(f"invalid {kind} {name!r}")
    return name


@dataclass(frozen=True)
class Keys:
    """The keys of one mechanism, all under ``root`` (``obik`` for the default mechanism, ``obik/<m>``)."""

    root: str = ROOT

    @property
    def service_prefix(self) -> str:
        return f"{self.root}/service"

    @property
    def services_all(self) -> str:
        return f"{self.service_prefix}/**"

    @property
    def model(self) -> str:
        return f"{self.root}/model"

    @property
    def model_latest(self) -> str:
        return f"{self.model}/latest"

    @property
    def model_versions(self) -> str:  # queryable: the kept versions (ModelVersions)
        return f"{self.model}/versions"

    @property
    def model_version_all(self) -> str:  # queryable: one kept version's model.json (model_version)
        return f"{self.model_versions}/*"

    @property
    def model_current(self) -> str:  # queryable: make a kept version current (MakeCurrent)
        return f"{self.model}/current"

    @property
    def joints(self) -> str:
        return f"{self.root}/joints"

    @property
    def sim_frames(self) -> str:
        return f"{self.root}/sim/frames"

    @property
    def sim_rig(self) -> str:
        return f"{self.root}/sim/rig"

    @property
    def sim_control(self) -> str:
        return f"{self.root}/sim/control"

    @property
    def sim_live(self) -> str:  # live frame sets (not recorded by the tracker)
        return f"{self.root}/sim/live"

    @property
    def sim_command(self) -> str:  # queryable: JointCommand in, SimState or a refusal out
        return f"{self.root}/sim/command"

    @property
    def tracks(self) -> str:
        return f"{self.root}/tracker/tracks"

    @property
    def estimate_workers_all(self) -> str:  # the estimate workers' queryables and liveliness tokens
        return f"{self.root}/estimate/*"

    def estimate_worker(self, worker: str) -> str:
        """Queryable and liveliness key of estimate worker ``worker``: EstimateRequest in, JointState out."""
        return f"{self.root}/estimate/{_one_level('worker id', worker)}"

    def estimate_worker_id(self, key: str) -> str:
        """The worker id of a key built by :meth:`estimate_worker`."""
        return key.removeprefix(f"{self.root}/estimate/")

    @property
    def run_status_prefix(self) -> str:
        return f"{self.root}/run/status"

    @property
    def run_status_all(self) -> str:
        return f"{self.run_status_prefix}/**"

    def service(self, name: str) -> str:
        """Liveliness key of a running service."""
        return f"{self.service_prefix}/{_one_level('service name', name)}"

    def service_name(self, key: str) -> str:
        """The service name of a liveliness key built by :meth:`service`."""
        return key.removeprefix(self.service_prefix + "/")

    def model_version(self, version: str) -> str:
        """Queryable key of one kept model version: its ``model.json``."""
        return f"{self.model_versions}/{_one_level('model version', version)}"

    def run_status(self, service_name: str) -> str:
        """Key on which a service reports the progress and failures of learning runs."""
        return f"{self.run_status_prefix}/{service_name}"


DEFAULT = Keys()
ANY_MECHANISM = Keys(f"{ROOT}/*")  # every named mechanism's keys at once (the bus's access control)


def mechanism_keys(mechanism: str | None) -> Keys:
    """The keys of ``mechanism``: the default mechanism's (:data:`DEFAULT`) for None or "", else those under
    ``obik/<mechanism>``; raises :class:`~shared.messages.InvalidName` for a name no mechanism may have."""
    return DEFAULT if not mechanism else Keys(f"{ROOT}/{check_mechanism(mechanism)}")


# The default mechanism's keys, by name.
SERVICE_PREFIX = DEFAULT.service_prefix
SERVICES_ALL = DEFAULT.services_all
MODEL = DEFAULT.model
MODEL_LATEST = DEFAULT.model_latest
JOINTS = DEFAULT.joints
MODEL_VERSIONS = DEFAULT.model_versions
MODEL_VERSION_ALL = DEFAULT.model_version_all
MODEL_CURRENT = DEFAULT.model_current
SIM_FRAMES = DEFAULT.sim_frames
SIM_RIG = DEFAULT.sim_rig
SIM_CONTROL = DEFAULT.sim_control
SIM_LIVE = DEFAULT.sim_live
SIM_COMMAND = DEFAULT.sim_command
TRACKS = DEFAULT.tracks
RUN_STATUS_PREFIX = DEFAULT.run_status_prefix
RUN_STATUS_ALL = DEFAULT.run_status_all
service = DEFAULT.service
service_name = DEFAULT.service_name
model_version = DEFAULT.model_version
run_status = DEFAULT.run_status

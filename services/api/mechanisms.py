"""The mechanisms one gateway serves (``API_MECHANISMS``), each with its model holder, its bus (``Runs``: estimates
out on its ``obik/<mechanism>/joints``, its learning runs) and its model registry. The first is the default
mechanism: the un-prefixed routes (``/v1/model``, ``/v1/estimate``, ...) are its; every mechanism's, the default's
too, are under ``/v1/mechanisms/{mechanism}/``. :func:`mechanism_dep` picks a request's mechanism by its path (422
for a name that is none, 404 for one not served); ``GET /v1/mechanisms`` lists them."""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from typing import Annotated, Any, Protocol

from fastapi import APIRouter, HTTPException, Path, Request

from services.api.estimates import Estimates
from services.api.gateway import ModelHolder
from services.api.registry import Registry
from shared import topics
from shared.messages import NAME_PATTERN, InvalidName, JointState, LearnRequest, RunStatus, check_name

PREFIX = "/v1/mechanisms/{mechanism}"  # the routes of one mechanism by name
MECHANISM = Path(description=f"a mechanism's name, as GET /v1/mechanisms lists them ({NAME_PATTERN})")
REFUSALS: dict[int | str, dict[str, Any]] = {
    404: {"description": "no mechanism of that name is served here"},
    422: {"description": f"not a mechanism's name ({NAME_PATTERN})"},
}


class Runs(Protocol):
    """What the routes need of a mechanism's bus: joint estimates out, learning runs started and followed, and
    the count of bus samples refused."""

    def publish(self, state: JointState) -> None: ...
    def learning(self) -> RunStatus | None: ...
    def last_failure(self) -> RunStatus | None: ...
    def start_run(self, request: LearnRequest) -> str | None: ...
    def rejected(self) -> dict[str, int]: ...


@dataclass(frozen=True)
class Mechanism:
    """One mechanism served: its name, its bus keys, its model, its bus and its registry (None without), and where
    its image sets are estimated (None: in the gateway's threads, :class:`~services.api.estimates.HereEstimates`)."""

    name: str
    holder: ModelHolder
    bus: Runs | None = None
    registry: Registry | None = None
    keys: topics.Keys = topics.DEFAULT
    estimates: Estimates | None = None


class Mechanisms:
    """The mechanisms served, the first being the default one; raises ValueError for a name given twice."""

    def __init__(self, served: Sequence[Mechanism]) -> None:
        names = [m.name for m in served]
        if not served or len(set(names)) != len(names):
            raise ValueError(f"a gateway serves one or more mechanisms, each named once, not {names}")
        self._by_name = {m.name: m for m in served}
        self.default = served[0]

    def __iter__(self) -> Iterator[Mechanism]:
        return iter(self._by_name.values())

    def named(self, name: str) -> Mechanism:
        """Mechanism ``name``; HTTP 422 for a name that is none, 404 for one not served."""
        try:
            check_name("mechanism", name)
        except InvalidName as exc:
            raise HTTPException(422, str(exc)) from exc
        found = self._by_name.get(name)
        if found is None:
            raise HTTPException(404, f"no mechanism {name!r} is served here (served: {', '.join(self._by_name)})")
        return found


def mechanism_dep(request: Request) -> Mechanism:
    """The request's mechanism: the one its path names (``/v1/mechanisms/{mechanism}/...``), else the default."""
    mechanisms: Mechanisms = request.app.state.mechanisms
    name = request.path_params.get("mechanism")
    return mechanisms.default if name is None else mechanisms.named(name)


def named_mechanism(request: Request, mechanism: Annotated[str, MECHANISM]) -> None:
    """The dependency of the routes under :data:`PREFIX`: documents their path's name and refuses a bad one before
    anything else is done."""
    request.app.state.mechanisms.named(mechanism)


listing = APIRouter(tags=["mechanisms"])


@listing.get("/v1/mechanisms")
def list_mechanisms(request: Request) -> dict[str, Any]:
    """The mechanisms served: each one's name, whether it is the default one (the un-prefixed routes'), the root
    of its bus keys and the model version it serves (null where none)."""
    mechanisms: Mechanisms = request.app.state.mechanisms
    entries = []
    for m in mechanisms:
        model = m.holder.get()
        entries.append(
            {
                "name": m.name,
                "default": m is mechanisms.default,
                "keys": m.keys.root,
                "version": None if model is None else model.version,
            }
        )
    return {"default": mechanisms.default.name, "mechanisms": entries}

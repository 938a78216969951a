"""Where the gateway's uploaded image sets are estimated: here, in this process's threads (:class:`HereEstimates`),
or by estimate workers on the bus (:class:`services.api.workers.WorkerPool`). Either takes an image set as it was
uploaded, with the client's stream, and answers a :class:`~shared.messages.JointState` or raises :class:`Refused`
with the HTTP status to answer."""

from __future__ import annotations

from typing import Protocol

import numpy as np

from services.api.errors import GatewayError, TooLarge, WrongType
from services.api.gateway import ModelHolder, estimate_images
from services.estimation.image_sets import Prepared
from shared.messages import JointState

Files = dict[str, tuple[bytes, str | None]]  # form field -> (bytes, content type), as uploaded


class Refused(Exception):
    """An image set not estimated: ``status`` the HTTP status (4xx the image set's fault, 5xx the estimator's),
    ``message`` naming the problem, ``retry_after`` seconds where trying again later may help."""

    def __init__(self, status: int, message: str, retry_after: int | None = None) -> None:
        super().__init__(message)
        self.status, self.message, self.retry_after = status, message, retry_after

    @classmethod
    def of(cls, exc: GatewayError) -> Refused:
        """The refusal of an image set the gateway's core refused."""
        status = 413 if isinstance(exc, TooLarge) else 415 if isinstance(exc, WrongType) else 422
        return cls(status, str(exc))


class Estimates(Protocol):
    def estimate(
        self, served: Prepared, files: Files, stream: str | None, started: float, arrival: int
    ) -> tuple[JointState, str | None]:
        """Joint values of the image set ``files`` with ``served``'s model, following ``stream`` (None: a cold
        start), the latency counted from ``started`` (``time.perf_counter()``), ``arrival`` the holder's number of
        it; also which worker estimated it (None: this process). Raises :class:`Refused`."""
        ...


def estimate_here(
    holder: ModelHolder,
    served: Prepared,
    files: Files,
    max_file_bytes: int,
    stream: str | None,
    started: float,
    arrival: int,
    continues: bool = True,
) -> JointState:
    """Estimate in this process, following ``stream`` (admitted to ``holder`` already) from where ``holder``
    remembers its last image set left off (unless not ``continues``: the stream starts afresh), and remember where
    this one leaves off."""
    if stream is not None and not continues:
        holder.forget(stream)
    try:
        last = None if stream is None else holder.last(served.model.version, stream)
        state, sightings = estimate_images(served, files, max_file_bytes, last, started)
    except GatewayError as exc:
        raise Refused.of(exc) from exc
    if stream is not None:
        holder.remember(served.model.version, np.array(state.position, float), sightings, arrival, stream)
    return state


class HereEstimates:
    """Image sets estimated in this process, each stream followed in ``holder``."""

    def __init__(self, holder: ModelHolder, max_file_bytes: int) -> None:
        self._holder, self._max_file_bytes = holder, max_file_bytes

    def estimate(
        self, served: Prepared, files: Files, stream: str | None, started: float, arrival: int
    ) -> tuple[JointState, str | None]:
        return self.follow(served, files, stream, started, arrival), None

    def follow(
        self, served: Prepared, files: Files, stream: str | None, started: float, arrival: int, continues: bool = True
    ) -> JointState:
        """:func:`estimate_here` with this holder."""
        return estimate_here(self._holder, served, files, self._max_file_bytes, stream, started, arrival, continues)

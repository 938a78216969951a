"""The learned model on the bus: published on ``obik/model`` so that late joiners get the latest (an advanced
publisher with a one-sample cache), and answered on ``obik/model/latest`` for a plain ``get`` (a named
mechanism's: ``obik/<mechanism>/model``, ``.../model/latest``; :class:`~shared.topics.Keys`)."""

from __future__ import annotations

import threading

import zenoh
import zenoh.ext

from shared import codec, topics
from shared.messages import ModelMessage


class ModelPublisher:
    def __init__(self, session: zenoh.Session, keys: topics.Keys = topics.DEFAULT) -> None:
        self._key = keys.model_latest
        self._latest: bytes | None = None
        self._lock = threading.Lock()
        self._pub = zenoh.ext.declare_advanced_publisher(
            session,
            keys.model,
            cache=zenoh.ext.CacheConfig(max_samples=1),
            publisher_detection=True,
            congestion_control=zenoh.CongestionControl.BLOCK,
            reliability=zenoh.Reliability.RELIABLE,
        )
        self._queryable = session.declare_queryable(self._key, self._on_query)

    def publish(self, message: ModelMessage) -> None:
        payload = codec.encode(message)
        with self._lock:
            self._latest = payload
        self._pub.put(payload)

    def _on_query(self, query: zenoh.Query) -> None:
        with self._lock:
            latest = self._latest
        if latest is None:
            query.reply_err("no model has been learned yet")
        else:
            query.reply(self._key, latest)

    def close(self) -> None:
        self._queryable.undeclare()
        self._pub.undeclare()


def fetch_latest(
    session: zenoh.Session, timeout_s: float = 5.0, keys: topics.Keys = topics.DEFAULT
) -> ModelMessage | None:
    """The latest model from ``obik/model/latest`` (``keys``' mechanism's), or None when no service has one."""
    for reply in session.get(keys.model_latest, timeout=timeout_s):
        if reply.ok is not None:
            return codec.decode(reply.ok.payload.to_bytes(), ModelMessage)
    return None

"""The model registry on the bus, answered by the structure service, which owns the model store (the keys of
its mechanism, :class:`~shared.topics.Keys`; a named mechanism's under ``obik/<mechanism>/``):

- ``obik/model/versions``: the kept versions, newest first (:class:`~shared.messages.ModelVersions`);
- ``obik/model/versions/<version>``: that version's ``model.json``, as written;
- ``obik/model/current`` with a :class:`~shared.messages.MakeCurrent`: make a kept version the current model (a
  rollback), answered with its :class:`~shared.messages.ModelVersion` once it is current on disk and published on
  ``obik/model`` (where the gateway takes it from).

A query that cannot be answered gets ``reply_err`` with a :class:`~shared.messages.RegistryRefusal` saying why.
Rollbacks are handled one at a time by a worker thread, not in the Zenoh callback."""

from __future__ import annotations

import json
from collections.abc import Callable

import zenoh

from services.structure.model_codec import Model, ModelError
from services.structure.store import ModelStore, UnknownVersion, describe
from shared import codec, topics
from shared.messages import InvalidName, MakeCurrent, ModelVersions, RegistryRefusal, check_name
from shared.service import Rejections, Stop, drain, guarded, spawn


def _refuse(query: zenoh.Query, exc: Exception) -> None:
    unknown = isinstance(exc, UnknownVersion | InvalidName)
    query.reply_err(codec.encode(RegistryRefusal(unknown=unknown, message=str(exc))))


class RegistryAnswers:
    """The registry's queryables over ``store``; ``make_current(version)`` makes a kept version current (on disk
    and on the bus) and returns it; ``made_current(model)`` is told afterwards, once the query is answered."""

    def __init__(
        self,
        session: zenoh.Session,
        store: ModelStore,
        make_current: Callable[[str], Model],
        made_current: Callable[[Model], None],
        stop: Stop,
        rejections: Rejections,
        keys: topics.Keys = topics.DEFAULT,
    ) -> None:
        self.store, self.keys = store, keys
        self._make_current, self._made_current = make_current, made_current
        self._queryables = [
            session.declare_queryable(keys.model_versions, guarded(self._on_versions, rejections)),
            session.declare_queryable(keys.model_version_all, guarded(self._on_version, rejections)),
        ]
        self._rollbacks = session.declare_queryable(keys.model_current, zenoh.handlers.FifoChannel(8))
        self._worker = spawn(
            "structure-registry", lambda: drain(self._rollbacks, stop, self._on_make_current, rejections), stop
        )

    def _on_versions(self, query: zenoh.Query) -> None:
        answer = ModelVersions(versions=self.store.catalogue(), keep=self.store.keep)
        query.reply(self.keys.model_versions, codec.encode(answer))

    def _on_version(self, query: zenoh.Query) -> None:
        key = str(query.key_expr)
        try:
            version = check_name("model version", key.removeprefix(self.keys.model_versions + "/"))
            doc = self.store.doc(version)
        except (ModelError, InvalidName) as exc:
            _refuse(query, exc)
            return
        query.reply(self.keys.model_version(version), json.dumps(doc).encode())

    def _on_make_current(self, query: zenoh.Query) -> None:
        try:
            request = codec.decode(query.payload.to_bytes() if query.payload else b"", MakeCurrent)
            model = self._make_current(request.version)
        except (ValueError, OSError) as exc:  # ModelError, UnknownVersion, CodecError, InvalidName; a disk fault
            _refuse(query, exc)
            return
        query.reply(self.keys.model_current, codec.encode(describe(model.version, model.doc, current=True)))
        query.drop()  # answered and finalised before the report is drawn
        self._made_current(model)

    def close(self) -> None:
        self._worker.join(timeout=10)
        self._rollbacks.undeclare()
        for q in self._queryables:
            q.undeclare()

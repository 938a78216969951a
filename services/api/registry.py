"""The model registry as the gateway's routes see it (:class:`Registry`): the kept versions, one version's
``model.json``, and making a kept version current again (a rollback). :class:`LocalRegistry` is a model store the
gateway owns (``obik serve``); :class:`BusRegistry` asks the structure service, which owns the stack's store, over
the bus (:mod:`services.structure.registry`); the model it makes current then reaches the gateway on ``obik/model``.

Each raises :class:`~services.structure.store.UnknownVersion` for a version not kept,
:class:`~services.structure.model_codec.ModelError` for one kept but unreadable and :class:`RegistryUnavailable`
where no one answers."""

from __future__ import annotations

import json
import threading
from typing import Any, Protocol

import zenoh

from services.api.gateway import ModelHolder
from services.structure.model_codec import ModelError
from services.structure.store import ModelStore, UnknownVersion, describe
from shared import codec, topics
from shared.messages import MakeCurrent, ModelVersion, ModelVersions, RegistryRefusal


class RegistryUnavailable(Exception):
    """No registry answers (no bus yet, no structure service on it, or an answer that cannot be read); the message
    says which."""


class Registry(Protocol):
    def versions(self) -> ModelVersions: ...
    def doc(self, version: str) -> dict[str, Any]: ...
    def make_current(self, version: str) -> ModelVersion: ...


class LocalRegistry:
    """``store``'s versions; a rollback switches the store's current model and swaps it into ``holder``."""

    def __init__(self, store: ModelStore, holder: ModelHolder) -> None:
        self.store, self.holder = store, holder
        self._lock = threading.Lock()

    def versions(self) -> ModelVersions:
        return ModelVersions(versions=self.store.catalogue(), keep=self.store.keep)

    def doc(self, version: str) -> dict[str, Any]:
        return self.store.doc(version)

    def make_current(self, version: str) -> ModelVersion:
        with self._lock:
            model = self.store.promote(version)
            self.holder.swap(model)
        return describe(model.version, model.doc, current=True)


class BusRegistry:
    """The structure service's registry, asked on its keys (``keys``' mechanism's); at most ``timeout_s`` for an
    answer."""

    def __init__(self, session: zenoh.Session, timeout_s: float, keys: topics.Keys = topics.DEFAULT) -> None:
        self._session, self._timeout_s, self._keys = session, timeout_s, keys

    def _ask(self, key: str, payload: bytes | None = None) -> bytes:
        for reply in self._session.get(key, payload=payload, timeout=self._timeout_s):
            if reply.ok is not None:
                return reply.ok.payload.to_bytes()
            refused = reply.err.payload.to_bytes() if reply.err is not None else b""
            refusal = _read(key, refused, RegistryRefusal)
            raise (UnknownVersion if refusal.unknown else ModelError)(refusal.message)
        raise RegistryUnavailable(f"no structure service answered on {key} within {self._timeout_s:g} s")

    def versions(self) -> ModelVersions:
        key = self._keys.model_versions
        return _read(key, self._ask(key), ModelVersions)

    def doc(self, version: str) -> dict[str, Any]:
        key = self._keys.model_version(version)
        try:
            doc = json.loads(self._ask(key))
        except ValueError as exc:
            raise RegistryUnavailable(f"the answer on {key} cannot be read: {exc}") from exc
        if not isinstance(doc, dict):
            raise RegistryUnavailable(f"the answer on {key} is not a JSON object")
        return doc

    def make_current(self, version: str) -> ModelVersion:
        key = self._keys.model_current
        return _read(key, self._ask(key, codec.encode(MakeCurrent(version=version))), ModelVersion)


def _read(key: str, payload: bytes, msg_type: type[codec.M]) -> codec.M:
    try:
        return codec.decode(payload, msg_type)
    except codec.CodecError as exc:
        raise RegistryUnavailable(f"the answer on {key} cannot be read: {exc}") from exc

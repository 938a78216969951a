"""The model directory (contracts), read and written here and nowhere else.

``MODEL_DIR/model.json`` is the current model: format ``obik.model/1``; ``sidecar`` names ``keypoints-<version>.npz``
with the keypoints' reference coordinates ``X`` (N, 3) world metres, body ``body`` (N,) (-1 unassigned), ORB
``descriptors`` (N, 32) uint8, ``camera`` (N,) index into ``camera_ids``, reference pixel ``uv`` (N, 2);
``reference`` names a folder ``reference-<version>`` with each camera's reference frame (``<camera_id>_rgb.png``
8-bit RGB, ``<camera_id>_depth.png`` 16-bit millimetres); ``figures`` names ``figures-<version>.npz``, the data
behind the paper's figures. Every version also keeps its own ``model-<version>.json``.

Writing is crash-safe: a version's files are written under temporary names, fsynced and renamed, and only then is
``model.json`` replaced (also fsynced), so a reader sees the old model or the new one, never a mix, and the
previous versions stay until the new one is complete. The store is the model registry: the newest ``keep``
versions (:data:`KEEP` unless told) are kept, the current one always, besides; :meth:`ModelStore.promote` makes a
kept version current again (a rollback: one fsynced switch of ``model.json``, no version removed). Versions are
ordered by when their ``model-<version>.json`` was written. A model is validated completely (:func:`decode_model`)
before anything of it is written.
"""

from __future__ import annotations

import io
import json
import os
import shutil
from collections.abc import Mapping
from dataclasses import replace
from pathlib import Path

import numpy as np

from services.structure.model_codec import Model, ModelError, decode_model, encode_sidecar
from shared.messages import InvalidName, ModelVersion, check_name, under

KEEP = 20  # versions kept on disk, the current one besides


class UnknownVersion(ModelError):
    """A model version the store does not keep (never learned, or pruned)."""


def _write(path: Path, data: bytes) -> None:
    """``data`` at ``path``, fsynced, through a temporary file renamed into place."""
    tmp = path.with_name(f".{path.name}.tmp")
    with open(tmp, "wb") as f:
        f.write(data)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


def _fsync_dir(path: Path) -> None:
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def describe(version: str, doc: Mapping, current: bool) -> ModelVersion:
    """The registry's entry of kept ``version``, whose ``model.json`` is ``doc``; raises ``ValueError`` where
    ``doc`` names another version (a damaged or hand-copied file)."""
    if doc.get("version") != version:
        raise ValueError(f"model-{version}.json names version {doc.get('version')!r}")
    created = doc.get("created", "")
    return ModelVersion(version, str(created), current, len(doc["bodies"]), len(doc["joints"]))


class ModelStore:
    """The model directory ``root``: save versions, load the current one or any kept version, make one current."""

    def __init__(self, root: Path, keep: int = KEEP) -> None:
        if keep < 1:
            raise ValueError(f"a model store keeps at least one version, not {keep}")
        self.root = Path(root)
        self.keep = keep

    def save(self, model: Model, figures: Mapping[str, np.ndarray] | None = None, current: bool = True) -> Model:
        """Write ``model`` as a version (validated first), make it current unless ``current`` is False, prune old
        versions; returns the model as written (its ``model.json`` naming its files)."""
        v = check_name("model version", model.version)
        self.root.mkdir(parents=True, exist_ok=True)
        doc = dict(model.doc)
        doc["sidecar"] = f"keypoints-{v}.npz"
        sidecar = encode_sidecar(model)
        decode_model(doc, sidecar, model.reference)
        _write(self.root / doc["sidecar"], sidecar)
        doc.pop("reference", None)
        if model.reference:
            doc["reference"] = self._write_reference(v, model.reference)
        doc.pop("figures", None)
        if figures:
            buf = io.BytesIO()
            np.savez_compressed(buf, **figures)  # type: ignore[arg-type]
            doc["figures"] = f"figures-{v}.npz"
            _write(self.root / doc["figures"], buf.getvalue())
        text = json.dumps(doc, indent=2).encode()
        self._write_newest(self.root / f"model-{v}.json", text)
        _fsync_dir(self.root)
        if current:
            _write(self.root / "model.json", text)
            _fsync_dir(self.root)
        self._prune()
        return replace(model, doc=doc)

    def _write_newest(self, path: Path, data: bytes) -> None:
        """``data`` written at ``path`` (a ``model-<version>.json``) with a modification time after every other
        version's, however coarse the file system's clock: the versions' order is theirs."""
        others = [p.stat().st_mtime_ns for p in self.root.glob("model-*.json") if p != path]
        _write(path, data)
        if others and path.stat().st_mtime_ns <= max(others):
            newest = max(others) + 1_000
            os.utime(path, ns=(newest, newest))

    def _write_reference(self, version: str, reference: Mapping[str, bytes]) -> str:
        name = f"reference-{version}"
        tmp = self.root / f".{name}.tmp"
        shutil.rmtree(tmp, ignore_errors=True)
        tmp.mkdir()
        for stem, png in reference.items():
            _write(under(tmp, f"{check_name('reference image', stem)}.png"), png)
        _fsync_dir(tmp)
        shutil.rmtree(self.root / name, ignore_errors=True)
        os.replace(tmp, self.root / name)
        return name

    def _doc_name(self, version: str | None) -> str:
        """The file of ``version`` (None: the current model); :class:`UnknownVersion` for a version not kept,
        :class:`InvalidName` for a name that is none."""
        if version is None:
            return "model.json"
        name = f"model-{check_name('model version', version)}.json"
        if not (self.root / name).is_file():
            kept = self.versions()
            held = f"{len(kept)} are, the newest {kept[0]}" if kept else "none is"
            raise UnknownVersion(f"no model version {version!r} is kept ({held})")
        return name

    def doc(self, version: str) -> dict:
        """``model-<version>.json`` of a kept version, as written; raises :class:`UnknownVersion` or
        :class:`ModelError`."""
        name = self._doc_name(version)
        try:
            doc = json.loads((self.root / name).read_text())
        except (OSError, ValueError) as exc:
            raise ModelError(f"invalid {name} in {self.root}: {type(exc).__name__}: {exc}") from exc
        if not isinstance(doc, dict):
            raise ModelError(f"invalid {name} in {self.root}: not a JSON object")
        return doc

    def load(self, version: str | None = None) -> Model:
        """The current model (``version`` None) or a kept version; raises :class:`ModelError` naming the problem
        (:class:`UnknownVersion` for a version not kept)."""
        name = self._doc_name(version)
        try:
            doc = json.loads((self.root / name).read_text())
            sidecar = under(self.root, doc["sidecar"]).read_bytes()
            reference = {}
            if doc.get("reference"):
                for png in sorted(under(self.root, doc["reference"]).glob("*.png")):
                    reference[png.stem] = png.read_bytes()
        except FileNotFoundError as exc:
            raise ModelError(f"no model in {self.root}: {exc.filename} is missing") from exc
        except (OSError, json.JSONDecodeError, UnicodeDecodeError, KeyError, TypeError, InvalidName) as exc:
            raise ModelError(f"invalid {name} in {self.root}: {type(exc).__name__}: {exc}") from exc
        return decode_model(doc, sidecar, reference)

    def figures(self, model: Model) -> dict[str, np.ndarray]:
        """The arrays behind the paper's figures of ``model`` (``figures-<version>.npz``), empty where none are kept
        or they cannot be read."""
        name = model.doc.get("figures")
        if not isinstance(name, str):
            return {}
        try:
            with np.load(under(self.root, name)) as npz:
                return {k: npz[k] for k in npz.files}
        except (OSError, ValueError, TypeError, InvalidName):
            return {}

    def write_report(self, files: Mapping[str, bytes]) -> Path:
        """``report/`` (:mod:`services.structure.report`): ``files`` written, files of an older report removed."""
        out = self.root / "report"
        out.mkdir(parents=True, exist_ok=True)
        for old in out.iterdir():
            if old.is_file() and old.name not in files:
                old.unlink()
        for name, data in files.items():
            _write(out / check_name("report file", name), data)
        return out / "index.html"

    def load_any(self) -> tuple[Model, str | None]:
        """The current model, or where it cannot be read, the newest kept version that can (with the reason the
        current one could not); raises :class:`ModelError` when none can."""
        try:
            return self.load(), None
        except ModelError as exc:
            for v in self.versions():
                try:
                    return self.load(v), str(exc)
                except (ModelError, InvalidName):
                    continue
            raise

    def versions(self) -> list[str]:
        """The versions kept, newest first."""
        found = []
        for path in self.root.glob("model-*.json"):
            try:
                found.append((path.stat().st_mtime_ns, path.name.removeprefix("model-").removesuffix(".json")))
            except FileNotFoundError:  # pruned meanwhile
                continue
        return [v for _, v in sorted(found, reverse=True)]

    def current_version(self) -> str | None:
        """The version ``model.json`` names, None where there is none or it cannot be read."""
        try:
            version = json.loads((self.root / "model.json").read_text()).get("version")
        except (OSError, ValueError, AttributeError):
            return None
        return version if isinstance(version, str) else None

    def catalogue(self) -> list[ModelVersion]:
        """Every kept version, newest first, with whether it is current and its bodies' and joints' counts (what
        its ``model-<version>.json`` says; one that cannot be read is left out)."""
        current = self.current_version()
        out = []
        for v in self.versions():
            try:
                out.append(describe(v, self.doc(v), v == current))
            except (ModelError, InvalidName, KeyError, TypeError, ValueError):
                continue
        return out

    def promote(self, version: str) -> Model:
        """Make kept ``version`` the current model (validated completely first); nothing is removed. Raises
        :class:`UnknownVersion` or :class:`ModelError`."""
        model = self.load(version)
        _write(self.root / "model.json", (self.root / self._doc_name(version)).read_bytes())
        _fsync_dir(self.root)
        return model

    def _prune(self) -> None:
        keep = set(self.versions()[: self.keep]) | {self.current_version()}
        for path in self.root.iterdir():
            prefix, _, rest = path.name.partition("-")
            if prefix not in ("model", "keypoints", "reference", "figures") or not rest:
                continue
            version = rest.removesuffix(".json").removesuffix(".npz")
            if version not in keep:
                shutil.rmtree(path) if path.is_dir() else path.unlink()

"""The one codec for every bus message.

A message without arrays is plain JSON (readable by any Zenoh subscriber). A message with arrays is
``MAGIC | u32 header length | JSON header | raw buffers``; in the header each array is replaced by
``{"__nd__": index, "dtype": str, "shape": [...], "offset": int, "nbytes": int}`` so dtype and shape travel
with the data and the buffers are never copied through JSON.
"""

from __future__ import annotations

import math
import struct
from typing import Any, TypeVar

import msgspec
import numpy as np

MAGIC = b"OBK\x01"
_LEN = struct.Struct("<I")

M = TypeVar("M", bound=msgspec.Struct)


def json_number(x: float | None) -> float | None:
    """``x`` as a JSON number: None (null) where it is None or not finite, which JSON cannot carry."""
    return float(x) if x is not None and math.isfinite(x) else None


class CodecError(ValueError):
    """A payload that is not a valid encoding of the expected message type."""


class ArrayRef(msgspec.Struct, frozen=True, rename={"start": "offset"}):
    """How the JSON header of a binary payload names one of its arrays."""

    dtype: str
    shape: list[int]
    start: int
    nbytes: int


def encode(msg: msgspec.Struct) -> bytes:
    """Bytes of ``msg``: JSON, or the binary framing when it holds numpy arrays."""
    buffers: list[bytes] = []
    offset = 0

    def enc_hook(obj: Any) -> Any:
        nonlocal offset
        if isinstance(obj, np.ndarray):
            data = np.ascontiguousarray(obj).tobytes()
            ref = {
                "__nd__": len(buffers),
                "dtype": obj.dtype.str,
                "shape": list(obj.shape),
                "offset": offset,
                "nbytes": len(data),
            }
            buffers.append(data)
            offset += len(data)
            return ref
        raise NotImplementedError(f"cannot encode {type(obj).__name__}")

    header = msgspec.json.encode(msg, enc_hook=enc_hook)
    if not buffers:
        return header
    return b"".join([MAGIC, _LEN.pack(len(header)), header, *buffers])


def decode(payload: bytes, msg_type: type[M]) -> M:
    """The ``msg_type`` message in ``payload``; raises :class:`CodecError` naming the problem."""
    if payload[:4] == MAGIC:
        if len(payload) < 8:
            raise CodecError("truncated binary header")
        (n,) = _LEN.unpack_from(payload, 4)
        header = payload[8 : 8 + n]
        body = memoryview(payload)[8 + n :]
    else:
        header, body = payload, memoryview(b"")

    def dec_hook(typ: type, obj: Any) -> Any:
        if typ is np.ndarray and isinstance(obj, dict) and "__nd__" in obj:
            ref = msgspec.convert(obj, ArrayRef)
            dtype = np.dtype(ref.dtype)
            if dtype.hasobject or ref.start < 0 or ref.nbytes < 0 or ref.start + ref.nbytes > len(body):
                raise CodecError(
                    f"array {ref.dtype} {ref.shape} at {ref.start}+{ref.nbytes} runs past the end of the payload"
                )
            arr = np.frombuffer(body[ref.start : ref.start + ref.nbytes], dtype=dtype)
            return arr.reshape(ref.shape)
        raise NotImplementedError(f"cannot decode {typ}")

    try:
        return msgspec.json.decode(header, type=msg_type, dec_hook=dec_hook)
    except CodecError as exc:
        raise CodecError(f"invalid {msg_type.__name__}: {exc}") from exc
    except (msgspec.DecodeError, msgspec.ValidationError, ValueError, TypeError, NotImplementedError) as exc:
        raise CodecError(f"invalid {msg_type.__name__}: {exc}") from exc

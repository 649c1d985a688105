"""The one wire format: a versioned msgpack envelope ``{"v": 1, "type": NAME, <fields>}``.

Decoding validates everything a consumer would otherwise trip over: the envelope,
the type, every field's kind, vector lengths, finiteness and ranges. Any problem
raises :class:`DecodeError` naming the field; nothing else escapes ``decode``.
Encoding validates with the same schema, so nothing invalid is ever published.

Vectors travel as msgpack arrays; numpy arrays as ``bin`` of little-endian values
(a 1440-beam scan is 5.8 kB, not 13 kB of float64 array elements).
"""

from __future__ import annotations

import dataclasses
import math
import typing
from collections.abc import Callable
from typing import Any, TypeVar

import msgpack
import numpy as np

from foam_common.messages import MESSAGE_TYPES

WIRE_VERSION = 1
MAX_PAYLOAD_BYTES = 16 * 1024 * 1024

T = TypeVar("T")


class DecodeError(ValueError):
    """A payload that is not a valid message; the text names the field."""


class _Field:
    __slots__ = ("check", "name", "optional", "to_wire")

    def __init__(self, name: str, check: Callable[[str, Any, dict], Any],
                 to_wire: Callable[[Any], Any], optional: bool) -> None:
        self.name, self.check, self.to_wire, self.optional = name, check, to_wire, optional


def _num(where: str, x: Any, meta: dict, *, integer: bool) -> Any:
    if isinstance(x, bool) or not isinstance(x, int | float) or (integer and isinstance(x, float)):
        raise DecodeError(f"{where}: expected {'an integer' if integer else 'a number'}, "
                          f"got {type(x).__name__}")
    if not integer:
        x = float(x)
        if not math.isfinite(x):
            if not (meta.get("inf") and x == math.inf):
                raise DecodeError(f"{where}: not finite ({x})")
            return x
    lo, hi = meta.get("lo"), meta.get("hi")
    if (lo is not None and x < lo) or (hi is not None and x > hi):
        raise DecodeError(f"{where}: {x} outside [{lo}, {hi}]")
    return x


def _scalar_checker(tp: Any) -> Callable[[str, Any, dict], Any]:
    if tp is bool:
        def check_bool(where: str, x: Any, meta: dict) -> bool:
            if not isinstance(x, bool):
                raise DecodeError(f"{where}: expected a bool, got {type(x).__name__}")
            return x
        return check_bool
    if tp is int:
        return lambda where, x, meta: _num(where, x, meta, integer=True)
    if tp is float:
        return lambda where, x, meta: _num(where, x, meta, integer=False)
    if tp is str:
        def check_str(where: str, x: Any, meta: dict) -> str:
            if not isinstance(x, str):
                raise DecodeError(f"{where}: expected a string, got {type(x).__name__}")
            if "choices" in meta and x not in meta["choices"]:
                raise DecodeError(f"{where}: {x!r} is not one of {list(meta['choices'])}")
            if len(x) > meta.get("max_len", 1 << 20):
                raise DecodeError(f"{where}: longer than {meta['max_len']} characters")
            return x
        return check_str
    if tp is bytes:
        def check_bytes(where: str, x: Any, meta: dict) -> bytes:
            if not isinstance(x, bytes):
                raise DecodeError(f"{where}: expected bin, got {type(x).__name__}")
            if len(x) > meta.get("max_len", MAX_PAYLOAD_BYTES):
                raise DecodeError(f"{where}: {len(x)} bytes is more than {meta['max_len']}")
            return x
        return check_bytes
    raise TypeError(f"codec: unsupported field type {tp!r}")


def _length(where: str, n: int, meta: dict, lengths: dict) -> None:
    if "same_len" in meta:
        want = lengths.get(meta["same_len"])
        if want is not None and n != want:
            raise DecodeError(f"{where}: length {n}, expected {want} "
                              f"(the length of {meta['same_len']})")
    if n < meta.get("min_len", 0) or n > meta.get("max_len", 1 << 24):
        raise DecodeError(f"{where}: length {n} outside "
                          f"[{meta.get('min_len', 0)}, {meta.get('max_len')}]")


def _compile_field(f: dataclasses.Field, tp: Any) -> _Field:
    meta = dict(f.metadata)
    optional = bool(meta.get("optional"))
    if optional:
        tp = next(a for a in typing.get_args(tp) if a is not type(None))
    origin = typing.get_origin(tp)
    if tp is np.ndarray:
        dtype = np.dtype(meta["dtype"]).newbyteorder("<")

        def check_array(where: str, x: Any, lengths: dict) -> np.ndarray:
            if not isinstance(x, bytes):
                raise DecodeError(f"{where}: expected bin of {dtype.name}, got {type(x).__name__}")
            if len(x) % dtype.itemsize:
                raise DecodeError(f"{where}: {len(x)} bytes is not a whole number of "
                                  f"{dtype.name} values")
            arr = np.frombuffer(x, dtype)
            _length(where, arr.size, meta, lengths)
            if not meta.get("nonfinite_ok") and not np.isfinite(arr).all():
                raise DecodeError(f"{where}: not finite")
            return arr.astype(dtype.newbyteorder("="), copy=False)

        def array_to_wire(v: Any) -> bytes:
            return np.ascontiguousarray(v, dtype).tobytes()

        return _Field(f.name, check_array, array_to_wire, optional)
    if origin is tuple:
        args = typing.get_args(tp)
        variadic = len(args) == 2 and args[1] is Ellipsis
        elem = _scalar_checker(args[0])
        fixed = None if variadic else len(args)

        def check_tuple(where: str, x: Any, lengths: dict) -> tuple:
            if not isinstance(x, list | tuple):
                raise DecodeError(f"{where}: expected an array, got {type(x).__name__}")
            if fixed is not None and len(x) != fixed:
                raise DecodeError(f"{where}: length {len(x)}, expected {fixed}")
            _length(where, len(x), meta, lengths)
            return tuple(elem(f"{where}[{i}]", v, meta) for i, v in enumerate(x))

        return _Field(f.name, check_tuple, lambda v: [_py(x) for x in v], optional)
    scalar = _scalar_checker(tp)
    return _Field(f.name, lambda where, x, lengths: scalar(where, x, meta), _py, optional)


_SCHEMAS: dict[type, list[_Field]] = {}


def _schema(cls: type) -> list[_Field]:
    sch = _SCHEMAS.get(cls)
    if sch is None:
        hints = typing.get_type_hints(cls)
        sch = [_compile_field(f, hints[f.name]) for f in dataclasses.fields(cls)]
        _SCHEMAS[cls] = sch
    return sch


def _validate(cls: type, get: Callable[[str], Any], has: Callable[[str], bool]) -> dict:
    values: dict[str, Any] = {}
    lengths: dict[str, int] = {}
    for fld in _schema(cls):
        where = f"{cls.__name__}.{fld.name}"
        if not has(fld.name):
            raise DecodeError(f"{where}: missing")
        raw = get(fld.name)
        if raw is None and fld.optional:
            values[fld.name] = None
            continue
        v = fld.check(where, raw, lengths)
        if isinstance(v, tuple | np.ndarray):
            lengths[fld.name] = len(v)
        values[fld.name] = v
    return values


def _py(v: Any) -> Any:
    """numpy scalars (np.float64, np.bool_) as the Python values msgpack expects."""
    return v.item() if isinstance(v, np.generic) else v


def encode(msg: Any) -> bytes:
    """The wire bytes of a message; raises DecodeError if the message is invalid."""
    cls = type(msg)
    if MESSAGE_TYPES.get(cls.__name__) is not cls:
        raise TypeError(f"codec: {cls.__name__} is not a registered message type")
    out: dict[str, Any] = {"v": WIRE_VERSION, "type": cls.__name__}
    for fld in _schema(cls):
        v = getattr(msg, fld.name)
        out[fld.name] = None if v is None else fld.to_wire(v)
    _validate(cls, out.__getitem__, out.__contains__)  # same checks as the receiver's
    return msgpack.packb(out, use_bin_type=True)


def decode(payload: bytes | bytearray | memoryview, expect: type[T] | None = None) -> T:
    """Decode and validate one message; ``expect`` pins its type."""
    if len(payload) > MAX_PAYLOAD_BYTES:
        raise DecodeError(f"payload: {len(payload)} bytes is more than {MAX_PAYLOAD_BYTES}")
    try:
        obj = msgpack.unpackb(bytes(payload), raw=False, strict_map_key=True, use_list=True,
                              max_bin_len=MAX_PAYLOAD_BYTES, max_str_len=1 << 20,
                              max_array_len=1 << 20, max_map_len=256)
    except Exception as exc:  # msgpack raises several types for truncated/garbage input
        raise DecodeError(f"payload: not a msgpack message ({type(exc).__name__}: {exc})") from None
    if not isinstance(obj, dict):
        raise DecodeError(f"envelope: expected a map, got {type(obj).__name__}")
    version = obj.get("v")
    if type(version) is not int or version != WIRE_VERSION:  # 1.0 and True are not 1 here
        raise DecodeError(f"envelope.v: unknown version {version!r} (this build reads "
                          f"{WIRE_VERSION})")
    name = obj.get("type")
    cls = MESSAGE_TYPES.get(name) if isinstance(name, str) else None
    if cls is None:
        raise DecodeError(f"envelope.type: unknown message type {name!r}")
    if expect is not None and cls is not expect:
        raise DecodeError(f"envelope.type: got {name}, expected {expect.__name__}")
    values = _validate(cls, obj.__getitem__, obj.__contains__)
    try:
        return cls(**values)
    except (TypeError, ValueError) as exc:  # cross-field checks in __post_init__
        raise DecodeError(str(exc)) from None

"""Generic CDR encoding of a message dict for any ROS 2 ``.msg`` text, through rosbags.

The recorder packs every topic with a hand-written encoder (``cdr_pack`` of the topic's
class, :mod:`continuum_wrench.logging._cdr_fast`). A topic class without one is encoded
here: its message definition (the ``ros2 bag`` form, dependencies after ``====`` lines
headed ``MSG: pkg/Type``) is registered in a rosbags typestore of its own (public API:
``get_typestore(Stores.EMPTY)``, ``get_types_from_msg``, ``serialize_cdr``), the message
dict becomes the typestore's message objects, and rosbags serialises them: the bytes
mcap_ros2 writes for the same dict (little-endian XCDR1; tests compare them).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
from rosbags.typesys import Stores, get_types_from_msg, get_typestore

__all__ = ["generic_encoder", "record_encoder"]

_NUMPY = {
    "bool": np.bool_,
    "byte": np.uint8,
    "char": np.uint8,
    "int8": np.int8,
    "uint8": np.uint8,
    "int16": np.int16,
    "uint16": np.uint16,
    "int32": np.int32,
    "uint32": np.uint32,
    "int64": np.int64,
    "uint64": np.uint64,
    "float32": np.float32,
    "float64": np.float64,
}


def _full_name(name: str) -> str:
    """``pkg/Type`` -> ``pkg/msg/Type`` (names already with ``/msg/`` unchanged)."""
    parts = name.split("/")
    return f"{parts[0]}/msg/{parts[1]}" if len(parts) == 2 else name


def _split(schema_name: str, msgdef: str) -> list[tuple[str, str]]:
    """(type name, .msg text) of the main message and each ``MSG:`` dependency."""
    out: list[tuple[str, str]] = []
    name, lines = schema_name, []
    for line in msgdef.splitlines():
        if line.startswith("====="):
            out.append((name, "\n".join(lines)))
            name, lines = "", []
        elif not name and line.startswith("MSG: "):
            name = _full_name(line[5:].strip())
        else:
            lines.append(line)
    out.append((name, "\n".join(lines)))
    return out


def generic_encoder(schema_name: str, msgdef: str) -> Callable[[dict[str, Any]], bytes]:
    """``message dict -> CDR bytes`` for ``schema_name`` defined by ``msgdef``."""
    store = get_typestore(Stores.EMPTY)
    types: dict[str, Any] = {}
    for name, text in _split(schema_name, msgdef):
        types.update(get_types_from_msg(text, name))
    store.register(types)

    def build(typename: str, value: dict[str, Any]) -> Any:
        _, fielddefs = store.fielddefs[typename]
        kwargs = {}
        for fname, desc in fielddefs:
            kwargs[fname] = convert(desc, value[fname])
        return store.types[typename](**kwargs)

    def convert(desc: Any, v: Any) -> Any:
        # a field's type, as rosbags describes it: (kind, 'pkg/msg/Type') for a message,
        # (kind, ('float64', bound)) for a primitive, (kind, (element, length)) for an
        # array or a sequence of ``element``
        _, arg = desc
        if isinstance(arg, str):
            return build(arg, v)
        if isinstance(arg[0], str):
            return v
        sub = arg[0]
        sarg = sub[1]
        if not isinstance(sarg, str) and isinstance(sarg[0], str) and sarg[0] in _NUMPY:
            dtype = _NUMPY[sarg[0]]
            if isinstance(v, bytes | bytearray | memoryview):  # uint8[] as bytes
                return np.frombuffer(bytes(v), dtype=np.uint8).astype(dtype)
            return np.asarray(v, dtype=dtype)
        return [convert(sub, x) for x in v]

    def encode(msg: dict[str, Any]) -> bytes:
        return bytes(store.serialize_cdr(build(schema_name, msg), schema_name))

    return encode


def record_encoder(topic_class: Any, fast: bool = True) -> Callable[[int, Any], bytes]:
    """``(stamp_ns, record) -> CDR bytes`` for a topic class: its hand-written ``cdr_pack``
    (``fast``), or its message dict through :func:`generic_encoder`; the same bytes."""
    if fast and topic_class.cdr_pack is not None:
        return topic_class.cdr_pack
    generic = generic_encoder(topic_class.schema_name, topic_class.msgdef)
    message = topic_class.message

    def encode(stamp_ns: int, r: Any) -> bytes:
        return generic(message(stamp_ns, r))

    return encode

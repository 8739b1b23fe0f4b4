"""Type stores for bag import and export: ROS 1 definitions, schema text, wire shapes.

ROS 1 and ROS 2 serialise the same message type with the same field layout except for
``std_msgs/Header`` (ROS 1 has a ``seq`` counter first); rosbags' byte-level converters
(``ros1_to_cdr``, ``cdr_to_ros1``) drop or insert that field when the store they run on
holds the ROS 2 header. This module builds those stores and compares wire layouts.
"""

from __future__ import annotations

import functools
from importlib import resources
from typing import TYPE_CHECKING, Final

from grasplog.errors import InputError

if TYPE_CHECKING:
    from rosbags.typesys.store import Typestore

__all__ = [
    "HEADER",
    "conversion_store",
    "ros1_definition",
    "ros1_typestore",
    "same_wire",
    "store_from_schema",
]

HEADER: Final = "std_msgs/msg/Header"
_IDL_SEPARATOR: Final = "=" * 80 + "\n"
_MSG_PACKAGE: Final = "grasplog_msgs"
#: Base types that travel as one byte either way (ROS 1 ``byte``/``char``, ROS 2 ``octet``).
_ONE_BYTE: Final = frozenset({"byte", "char", "octet", "int8", "uint8"})


@functools.cache
def ros1_typestore() -> Typestore:
    """ROS 1 Noetic's types with ``grasplog_msgs`` added (their ROS 1 md5sums follow)."""
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    store = get_typestore(Stores.ROS1_NOETIC)
    folder = resources.files("grasplog") / "msg"
    add = {}
    for path in sorted(folder.iterdir(), key=lambda p: p.name):
        if path.name.endswith(".msg"):
            name = path.name.removesuffix(".msg")
            add.update(get_types_from_msg(path.read_text(encoding="utf-8"), f"{_MSG_PACKAGE}/msg/{name}"))
    store.register(add)
    return store


def store_from_schema(name: str, encoding: str, text: str) -> Typestore:
    """A store holding the types of one ``ros2msg`` or ``ros2idl`` schema (main type ``name``)."""
    from rosbags.typesys import Stores, get_types_from_idl, get_types_from_msg, get_typestore
    from rosbags.typesys.base import TypesysError

    store = get_typestore(Stores.EMPTY)
    try:
        if encoding == "ros2msg":
            store.register(get_types_from_msg(text, name))
        elif encoding == "ros2idl":
            parts = text.split(_IDL_SEPARATOR)[1:] if text.startswith(_IDL_SEPARATOR) else [text]
            for part in parts:
                idl = part.split("\n", 1)[1] if part.startswith("IDL: ") else part
                store.register(get_types_from_idl(idl))
        else:
            msg = (
                f"the schema of {name} is in {encoding!r}; ROS bags carry 'ros2msg' or 'ros2idl' definitions"
            )
            raise InputError(msg)
    except TypesysError as err:
        msg = f"the {encoding} definition of {name} does not parse ({err}); the file's schema is corrupt"
        raise InputError(msg) from err
    if name not in store.fielddefs:
        msg = f"the {encoding} schema named {name} does not define {name}; the file's schema is corrupt"
        raise InputError(msg)
    return store


def conversion_store(source: Typestore) -> Typestore:
    """``source``'s types with the ROS 2 header, for ``ros1_to_cdr``/``cdr_to_ros1``."""
    from rosbags.typesys import Stores, get_typestore

    header = get_typestore(Stores.ROS2_JAZZY).fielddefs[HEADER]
    store = get_typestore(Stores.EMPTY)
    store.register({**source.fielddefs, HEADER: header})
    return store


def ros1_definition(msgtype: str, ros2: Typestore) -> tuple[str, str]:
    """The ROS 1 message definition and md5sum of ``msgtype``, whose layout ``ros2`` holds.

    Noetic's (or ``grasplog_msgs``') definition when its wire layout is ``ros2``'s, so
    that ROS 1 tools find the md5sum they know; otherwise one generated from ``ros2``'s
    types with the ROS 1 header.
    """
    from rosbags.typesys import Stores, get_typestore

    known = ros1_typestore()
    if msgtype in known.fielddefs and same_wire(ros2, known, msgtype):
        return known.generate_msgdef(msgtype, ros_version=1)
    store = get_typestore(Stores.EMPTY)
    store.register({**ros2.fielddefs, HEADER: known.fielddefs[HEADER]})
    return store.generate_msgdef(msgtype, ros_version=1)


def same_wire(a: Typestore, b: Typestore, msgtype: str, *, b_type: str | None = None) -> bool:
    """True when ``msgtype`` in ``a`` and ``b_type`` (default the same) in ``b`` serialise alike.

    Field names may differ (ROS 1 ``K``, ROS 2 ``k``); headers count as alike, since the
    converters handle ROS 1's ``seq``.
    """
    other = msgtype if b_type is None else b_type
    if msgtype == HEADER and other == HEADER:
        return True
    if msgtype not in a.fielddefs or other not in b.fielddefs:
        return False
    fields_a = a.fielddefs[msgtype][1]
    fields_b = b.fielddefs[other][1]
    if len(fields_a) != len(fields_b):
        return False
    return all(_same_desc(a, b, da, db) for (_, da), (_, db) in zip(fields_a, fields_b, strict=True))


def _same_desc(a: Typestore, b: Typestore, da: object, db: object) -> bool:
    from rosbags.interfaces import Nodetype

    assert isinstance(da, tuple)
    assert isinstance(db, tuple)
    kind_a, arg_a = da
    kind_b, arg_b = db
    if kind_a != kind_b:
        return False
    if kind_a == Nodetype.BASE:
        name_a, name_b = arg_a[0], arg_b[0]
        return bool(name_a == name_b or (name_a in _ONE_BYTE and name_b in _ONE_BYTE))
    if kind_a == Nodetype.NAME:
        return same_wire(a, b, str(arg_a), b_type=str(arg_b))
    if kind_a == Nodetype.ARRAY and arg_a[1] != arg_b[1]:
        return False
    return _same_desc(a, b, arg_a[0], arg_b[0])

"""The arm link's datagram format (seed 000 sends grasp coordinates to its arm over UDP).

Every datagram, request or reply, is::

    offset size  field
    0      2     magic b"GL"
    2      1     version (1)
    3      1     type: HELLO 0x01, COMMAND 0x02, STATE_REQUEST 0x03 (client → arm);
                       WELCOME 0x81, ACK 0x82, STATE 0x83 (arm → client)
    4      4     client id (u32)
    8      8     epoch (u64): the arm server's random session number, learnt from WELCOME
    16     8     sequence (u64): strictly increasing per client; a reply repeats its request's
    24     2     payload length (u16)
    26     n     payload
    26+n   32    HMAC-SHA256 over bytes [0, 26+n) with the shared key

big-endian, at most :data:`MAX_DATAGRAM_BYTES`. A receiver checks, in this order:
size, magic, version, declared length against the real one, HMAC, type, epoch (commands
and state requests), sequence, payload. A datagram failing a check is counted under
the check's name (:data:`REJECT_REASONS`) and never executed; only authenticated
requests get a reply (an ACK with a non-zero status for a stale epoch, an out-of-order
sequence or a command the arm refuses), so a forger learns nothing.

Payloads (strings are u8 length + UTF-8, float64 throughout, NaN allowed where the
value type allows it):

- COMMAND: ``ArmCommand`` (:func:`encode_command`).
- ACK: status u8 (:data:`ACK_STATUS`) + reason string.
- STATE: ``ArmState`` (:func:`encode_state`).
- WELCOME, HELLO, STATE_REQUEST: empty.
"""

from __future__ import annotations

import hashlib
import hmac
import struct
from dataclasses import dataclass
from typing import Final

from grasplog.errors import ArmLinkError
from grasplog.types import ArmCommand, ArmCommandKind, ArmState, Pose

__all__ = [
    "ACK_STATUS",
    "HEADER_BYTES",
    "MAC_BYTES",
    "MAX_DATAGRAM_BYTES",
    "MIN_KEY_BYTES",
    "MSG_ACK",
    "MSG_COMMAND",
    "MSG_HELLO",
    "MSG_STATE",
    "MSG_STATE_REQUEST",
    "MSG_WELCOME",
    "PROTOCOL_VERSION",
    "REJECT_REASONS",
    "Datagram",
    "ProtocolReject",
    "check_key",
    "decode_ack",
    "decode_command",
    "decode_state",
    "encode_ack",
    "encode_command",
    "encode_state",
    "pack",
    "unpack",
]

PROTOCOL_VERSION: Final = 1
MAGIC: Final = b"GL"
MAX_DATAGRAM_BYTES: Final = 1400
MAC_BYTES: Final = 32
MIN_KEY_BYTES: Final = 16
_HEADER = struct.Struct(">2sBBIQQH")
HEADER_BYTES: Final = _HEADER.size

MSG_HELLO: Final = 0x01
MSG_COMMAND: Final = 0x02
MSG_STATE_REQUEST: Final = 0x03
MSG_WELCOME: Final = 0x81
MSG_ACK: Final = 0x82
MSG_STATE: Final = 0x83
REQUEST_TYPES: Final = frozenset({MSG_HELLO, MSG_COMMAND, MSG_STATE_REQUEST})
REPLY_TYPES: Final = frozenset({MSG_WELCOME, MSG_ACK, MSG_STATE})

#: Why a datagram was rejected, in the order the checks run.
REJECT_REASONS: Final = (
    "oversized",
    "truncated",
    "bad_magic",
    "wrong_version",
    "length_mismatch",
    "bad_hmac",
    "unknown_type",
    "stale_epoch",
    "out_of_order",
    "duplicate",
    "malformed_payload",
    "refused_upstream",
    "unsafe",
)

#: ACK status codes: 0 accepted, the others name why the arm did not execute the command.
ACK_STATUS: Final[dict[int, str]] = {
    0: "accepted",
    1: "stale_epoch",
    2: "out_of_order",
    3: "malformed_payload",
    4: "refused_upstream",
    5: "unsafe",
}

_KINDS: Final[tuple[ArmCommandKind, ...]] = ("move_joints", "move_cartesian", "gripper", "stop")
_COMMAND_HEAD = struct.Struct(">qqBBqdd")
_STATE_HEAD = struct.Struct(">qd")


class ProtocolReject(ArmLinkError):  # noqa: N818 - named for the outcome, as the counters are
    """A datagram failed a check; ``reason`` is one of :data:`REJECT_REASONS`."""

    def __init__(self, reason: str, detail: str) -> None:
        super().__init__(f"arm link datagram rejected ({reason}): {detail}")
        self.reason = reason


@dataclass(frozen=True, slots=True)
class Datagram:
    """A checked datagram: header fields and payload (the MAC already verified)."""

    msg_type: int
    client_id: int
    epoch: int
    sequence: int
    payload: bytes


def check_key(key: bytes) -> bytes:
    """The shared HMAC key, refused when shorter than :data:`MIN_KEY_BYTES`."""
    if not isinstance(key, bytes) or len(key) < MIN_KEY_BYTES:
        got = f"{len(key)} bytes" if isinstance(key, bytes) else type(key).__name__
        msg = f"the arm link key must be at least {MIN_KEY_BYTES} random bytes, got {got}; use secrets.token_bytes(32)"
        raise ArmLinkError(msg)
    return key


def pack(msg_type: int, *, client_id: int, epoch: int, sequence: int, payload: bytes, key: bytes) -> bytes:
    """One authenticated datagram."""
    body_len = HEADER_BYTES + len(payload) + MAC_BYTES
    if body_len > MAX_DATAGRAM_BYTES:
        msg = f"an arm link datagram holds at most {MAX_DATAGRAM_BYTES} bytes, this one would hold {body_len}; send fewer joints or shorter names"
        raise ArmLinkError(msg)
    head = _HEADER.pack(MAGIC, PROTOCOL_VERSION, msg_type, client_id, epoch, sequence, len(payload))
    body = head + payload
    return body + hmac.new(key, body, hashlib.sha256).digest()


def unpack(datagram: bytes, *, key: bytes) -> Datagram:
    """Check a received datagram; raises :class:`ProtocolReject` with the failed check."""
    size = len(datagram)
    if size > MAX_DATAGRAM_BYTES:
        raise ProtocolReject("oversized", f"{size} bytes > {MAX_DATAGRAM_BYTES}")
    if size < HEADER_BYTES + MAC_BYTES:
        raise ProtocolReject("truncated", f"{size} bytes < {HEADER_BYTES + MAC_BYTES}")
    magic, version, msg_type, client_id, epoch, sequence, length = _HEADER.unpack_from(datagram)
    if magic != MAGIC:
        raise ProtocolReject("bad_magic", f"magic {magic!r}")
    if version != PROTOCOL_VERSION:
        raise ProtocolReject("wrong_version", f"version {version}, this side speaks {PROTOCOL_VERSION}")
    if HEADER_BYTES + length + MAC_BYTES != size:
        raise ProtocolReject("length_mismatch", f"declares {length} payload bytes in a {size}-byte datagram")
    body, mac = datagram[:-MAC_BYTES], datagram[-MAC_BYTES:]
    if not hmac.compare_digest(mac, hmac.new(key, body, hashlib.sha256).digest()):
        raise ProtocolReject("bad_hmac", "the HMAC does not match the shared key")
    if msg_type not in REQUEST_TYPES and msg_type not in REPLY_TYPES:
        raise ProtocolReject("unknown_type", f"type 0x{msg_type:02x}")
    return Datagram(msg_type, client_id, epoch, sequence, body[HEADER_BYTES:])


# --------------------------------------------------------------------------- payloads


class _Reader:
    """Typed, bounds-checked reads from a payload."""

    def __init__(self, data: bytes) -> None:
        self.data = data
        self.offset = 0

    def _take(self, fmt: struct.Struct) -> tuple[int | float | bytes, ...]:
        if self.offset + fmt.size > len(self.data):
            raise ProtocolReject("malformed_payload", "payload ends early")
        values: tuple[int | float | bytes, ...] = fmt.unpack_from(self.data, self.offset)
        self.offset += fmt.size
        return values

    def u8(self) -> int:
        return int(self._take(_U8)[0])

    def i64(self) -> int:
        return int(self._take(_I64)[0])

    def f64(self) -> float:
        return float(self._take(_F64)[0])

    def floats(self, count: int) -> tuple[float, ...]:
        return tuple(float(v) for v in self._take(struct.Struct(f">{count}d")))

    def string(self) -> str:
        length = self.u8()
        end = self.offset + length
        if end > len(self.data):
            raise ProtocolReject("malformed_payload", "string runs past the payload")
        try:
            text = self.data[self.offset : end].decode("utf-8")
        except UnicodeDecodeError as err:
            raise ProtocolReject("malformed_payload", "string is not UTF-8") from err
        self.offset = end
        return text

    def done(self) -> None:
        if self.offset != len(self.data):
            raise ProtocolReject("malformed_payload", f"{len(self.data) - self.offset} trailing bytes")


_U8 = struct.Struct(">B")
_I64 = struct.Struct(">q")
_F64 = struct.Struct(">d")


def _string(text: str) -> bytes:
    raw = text.encode("utf-8")
    if len(raw) > 255:
        msg = f"arm link strings hold at most 255 bytes, got {len(raw)}: {text[:40]!r}..."
        raise ArmLinkError(msg)
    return _U8.pack(len(raw)) + raw


def _doubles(values: tuple[float, ...]) -> bytes:
    return struct.pack(f">{len(values)}d", *values)


def encode_command(command: ArmCommand) -> bytes:
    """The COMMAND payload of an ``ArmCommand``."""
    if command.kind not in _KINDS:
        msg = f"unknown arm command kind {command.kind!r}; kinds are {', '.join(_KINDS)}"
        raise ArmLinkError(msg)
    if len(command.joint_names) > 32 or len(command.target_rad) > 32:
        msg = f"an arm command carries at most 32 joints, got {len(command.joint_names)}"
        raise ArmLinkError(msg)
    pose = command.pose_base
    parts = [
        _COMMAND_HEAD.pack(
            command.stamp_ns,
            command.sequence,
            _KINDS.index(command.kind),
            (1 if command.accepted else 0) | (2 if pose is not None else 0),
            command.instance_id,
            command.max_velocity_rad_s,
            command.gripper_width_m,
        ),
        _U8.pack(len(command.joint_names)),
        *(_string(n) for n in command.joint_names),
        _U8.pack(len(command.target_rad)),
        _doubles(tuple(command.target_rad)),
    ]
    if pose is not None:
        parts.extend((_doubles((*pose.position_m, *pose.orientation_xyzw)), _string(pose.frame_id)))
    parts.append(_string(command.reason[:255]))
    return b"".join(parts)


def decode_command(payload: bytes) -> ArmCommand:
    """The ``ArmCommand`` of a COMMAND payload (``ProtocolReject`` when malformed)."""
    reader = _Reader(payload)
    stamp_ns, sequence = reader.i64(), reader.i64()
    kind, flags = reader.u8(), reader.u8()
    instance_id = reader.i64()
    max_velocity, gripper_width = reader.f64(), reader.f64()
    if kind >= len(_KINDS) or flags > 3:
        raise ProtocolReject("malformed_payload", f"kind {kind} / flags {flags}")
    names = tuple(reader.string() for _ in range(reader.u8()))
    targets = reader.floats(reader.u8())
    pose = None
    if flags & 2:
        x, y, z, qx, qy, qz, qw = reader.floats(7)
        pose = Pose(position_m=(x, y, z), orientation_xyzw=(qx, qy, qz, qw), frame_id=reader.string())
    reason = reader.string()
    reader.done()
    return ArmCommand(
        stamp_ns=stamp_ns,
        sequence=sequence,
        kind=_KINDS[kind],
        joint_names=names,
        target_rad=targets,
        pose_base=pose,
        gripper_width_m=gripper_width,
        max_velocity_rad_s=max_velocity,
        accepted=bool(flags & 1),
        reason=reason,
        instance_id=instance_id,
    )


def encode_ack(status: int, reason: str = "") -> bytes:
    """The ACK payload: a status of :data:`ACK_STATUS` and a reason."""
    return _U8.pack(status) + _string(reason[:255])


def decode_ack(payload: bytes) -> tuple[int, str]:
    """``(status, reason)`` of an ACK payload."""
    reader = _Reader(payload)
    status = reader.u8()
    reason = reader.string()
    reader.done()
    if status not in ACK_STATUS:
        raise ProtocolReject("malformed_payload", f"ack status {status}")
    return status, reason


def encode_state(state: ArmState) -> bytes:
    """The STATE payload of an ``ArmState``."""
    n = len(state.joint_names)
    if n > 32 or len(state.position_rad) != n or len(state.velocity_rad_s) > n or len(state.effort) > n:
        msg = f"an arm state carries at most 32 joints with one position each, got {n} names and {len(state.position_rad)} positions"
        raise ArmLinkError(msg)
    return b"".join(
        (
            _STATE_HEAD.pack(state.stamp_ns, state.gripper_width_m),
            _U8.pack(n),
            *(_string(name) for name in state.joint_names),
            _doubles(tuple(state.position_rad)),
            _U8.pack(len(state.velocity_rad_s)),
            _doubles(tuple(state.velocity_rad_s)),
            _U8.pack(len(state.effort)),
            _doubles(tuple(state.effort)),
        )
    )


def decode_state(payload: bytes) -> ArmState:
    """The ``ArmState`` of a STATE payload (``ProtocolReject`` when malformed)."""
    reader = _Reader(payload)
    stamp_ns, gripper = reader.i64(), reader.f64()
    n = reader.u8()
    names = tuple(reader.string() for _ in range(n))
    positions = reader.floats(n)
    velocities = reader.floats(reader.u8())
    effort = reader.floats(reader.u8())
    reader.done()
    if len(velocities) > n or len(effort) > n:
        raise ProtocolReject("malformed_payload", "more velocities or efforts than joints")
    return ArmState(
        stamp_ns=stamp_ns,
        joint_names=names,
        position_rad=positions,
        velocity_rad_s=velocities,
        effort=effort,
        gripper_width_m=gripper,
    )

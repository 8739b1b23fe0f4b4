"""The UDP arm link on real loopback sockets: good commands run, every bad datagram is counted, never run."""

from __future__ import annotations

import dataclasses
import hashlib
import hmac
import math
import socket
import struct
from collections.abc import Iterator

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from grasplog.errors import ArmLinkError
from grasplog.pipeline.kinematics import load_robot
from grasplog.recorder import arm_protocol as proto
from grasplog.recorder.arm_link import UdpArmLink
from grasplog.recorder.sim_arm import ArmServer, SimulatedArm
from grasplog.types import ArmCommand, ArmState, Pose

KEY = bytes(range(32))
ROBOT = load_robot("tm5_900")
HOME = tuple(ROBOT.home_rad)
CLIENT = 77


def _move(q: tuple[float, ...], *, sequence: int = 0, accepted: bool = True) -> ArmCommand:
    return ArmCommand(
        stamp_ns=42,
        sequence=sequence,
        kind="move_joints",
        joint_names=ROBOT.joint_names,
        target_rad=q,
        max_velocity_rad_s=0.5,
        accepted=accepted,
        reason="" if accepted else "refused in the test",
    )


@pytest.fixture
def arm() -> SimulatedArm:
    return SimulatedArm(ROBOT)


@pytest.fixture
def server(arm: SimulatedArm) -> Iterator[ArmServer]:
    with ArmServer(arm, key=KEY, epoch=1234) as srv:
        yield srv


@pytest.fixture
def link(server: ArmServer) -> Iterator[UdpArmLink]:
    with UdpArmLink(server.address, key=KEY, timeout_s=1.0, client_id=CLIENT) as lnk:
        yield lnk


@pytest.fixture
def raw(server: ArmServer) -> Iterator[socket.socket]:
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.connect(server.address)
    sock.settimeout(1.0)
    yield sock
    sock.close()


def _datagram(
    msg_type: int, payload: bytes, *, sequence: int, epoch: int = 1234, client: int = 9, key: bytes = KEY
) -> bytes:
    return proto.pack(msg_type, client_id=client, epoch=epoch, sequence=sequence, payload=payload, key=key)


def _resign(body: bytes, key: bytes = KEY) -> bytes:
    return body + hmac.new(key, body, hashlib.sha256).digest()


# --------------------------------------------------------------------------- good traffic


def test_good_command_is_acknowledged_and_executed(
    arm: SimulatedArm, server: ArmServer, link: UdpArmLink
) -> None:
    target = (HOME[0] + 0.2, *HOME[1:])
    assert link.send(_move(target)) is True
    assert link.last_ack == ("accepted", "")
    arm.advance_to(2_000_000_000)
    state = link.state()
    assert state is not None
    np.testing.assert_allclose(state.position_rad, target)
    assert state.joint_names == ROBOT.joint_names
    assert server.acknowledged == 1
    assert arm.executed == 1
    assert server.rejected == {}


def test_unsafe_command_is_answered_false_and_not_executed(
    arm: SimulatedArm, server: ArmServer, link: UdpArmLink
) -> None:
    assert link.send(_move((10.0, *HOME[1:]))) is False
    assert link.last_ack[0] == "unsafe"
    assert "shoulder_1_joint" in link.last_ack[1]
    assert arm.executed == 0
    assert server.rejected == {"unsafe": 1}


def test_link_refuses_to_send_a_refused_command(link: UdpArmLink) -> None:
    with pytest.raises(ArmLinkError, match="refused by the safety envelope"):
        link.send(_move(HOME, accepted=False))


def test_closed_link(link: UdpArmLink) -> None:
    link.close()
    assert link.state() is None
    with pytest.raises(ArmLinkError, match="closed"):
        link.send(_move(HOME))


# --------------------------------------------------------------------------- bad datagrams


def _bad_datagrams() -> dict[str, bytes]:
    command = proto.encode_command(_move(HOME))
    good = _datagram(proto.MSG_COMMAND, command, sequence=5)
    body = good[: -proto.MAC_BYTES]
    return {
        "oversized": b"\0" * (proto.MAX_DATAGRAM_BYTES + 1),
        "truncated": good[:20],
        "bad_magic": _resign(b"XX" + body[2:]),
        "wrong_version": _resign(body[:2] + bytes([2]) + body[3:]),
        "length_mismatch": _resign(body[:24] + struct.pack(">H", len(command) - 1) + body[26:]),
        "bad_hmac": _datagram(
            proto.MSG_COMMAND, command, sequence=5, key=b"another key of 32 bytes........."
        ),
        "unknown_type": _datagram(0x42, command, sequence=5),
        "stale_epoch": _datagram(proto.MSG_COMMAND, command, sequence=5, epoch=99),
        "malformed_payload": _datagram(proto.MSG_COMMAND, command[:-3], sequence=5),
        "refused_upstream": _datagram(
            proto.MSG_COMMAND, proto.encode_command(_move(HOME, accepted=False)), sequence=5
        ),
        "reply_type": _datagram(proto.MSG_ACK, proto.encode_ack(0), sequence=5),
    }


@pytest.mark.parametrize("reason", sorted(_bad_datagrams()))
def test_every_bad_datagram_is_counted_by_reason_and_never_executed(
    reason: str, arm: SimulatedArm, server: ArmServer, link: UdpArmLink, raw: socket.socket
) -> None:
    raw.send(_bad_datagrams()[reason])
    assert link.state() is not None  # the server handles datagrams in order: the bad one is counted now
    expected = "unknown_type" if reason == "reply_type" else reason
    assert server.rejected == {expected: 1}
    assert arm.executed == 0
    assert arm.idle


def test_unauthenticated_datagrams_get_no_reply(raw: socket.socket) -> None:
    raw.settimeout(0.2)
    for reason in ("bad_hmac", "bad_magic", "truncated", "oversized"):
        raw.send(_bad_datagrams()[reason])
        with pytest.raises(TimeoutError):
            raw.recv(2048)


def test_replayed_and_out_of_order_datagrams(
    arm: SimulatedArm, server: ArmServer, raw: socket.socket
) -> None:
    first = _datagram(proto.MSG_COMMAND, proto.encode_command(_move((HOME[0] + 0.1, *HOME[1:]))), sequence=10)
    raw.send(first)
    ack = proto.unpack(raw.recv(2048), key=KEY)
    assert proto.decode_ack(ack.payload) == (0, "")
    # A replay of the same datagram: the cached ACK again, nothing executed twice.
    raw.send(first)
    assert raw.recv(2048) == _last_reply(server, 9)
    assert arm.executed == 1
    # An older sequence: refused with an ACK saying so.
    older = _datagram(proto.MSG_COMMAND, proto.encode_command(_move(HOME)), sequence=3)
    raw.send(older)
    status, detail = proto.decode_ack(proto.unpack(raw.recv(2048), key=KEY).payload)
    assert proto.ACK_STATUS[status] == "out_of_order"
    assert "sequence 3" in detail
    assert arm.executed == 1
    assert server.rejected == {"duplicate": 1, "out_of_order": 1}


def _last_reply(server: ArmServer, client: int) -> bytes:
    return server._clients[client][1]


def test_wrong_key_times_out_with_a_clear_message(server: ArmServer) -> None:
    with (
        UdpArmLink(server.address, key=b"z" * 32, timeout_s=0.05, retries=1) as link,
        pytest.raises(ArmLinkError, match=r"did not answer HELLO .* 2 tries.*same key"),
    ):
        link.state()
    assert server.rejected == {"bad_hmac": 2}


def test_no_server_times_out() -> None:
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", 0))
    address = sock.getsockname()
    sock.close()  # nothing listens there now
    with (
        UdpArmLink(address, key=KEY, timeout_s=0.05, retries=2) as link,
        pytest.raises(ArmLinkError, match="3 tries"),
    ):
        link.send(_move(HOME))


def test_client_re_handshakes_after_a_server_restart(arm: SimulatedArm) -> None:
    with ArmServer(arm, key=KEY, epoch=1) as first:
        address = first.address
        link = UdpArmLink(address, key=KEY, timeout_s=0.5, client_id=CLIENT)
        assert link.send(_move((HOME[0] + 0.1, *HOME[1:])))
    with ArmServer(arm, key=KEY, port=address[1], epoch=2) as second:
        assert link.send(_move((HOME[0] + 0.2, *HOME[1:]))), link.last_ack
        assert second.rejected == {"stale_epoch": 1}
    link.close()
    assert arm.executed == 2


def test_key_and_bind_checks(arm: SimulatedArm) -> None:
    with pytest.raises(ArmLinkError, match="at least 16"):
        ArmServer(arm, key=b"short")
    with pytest.raises(ArmLinkError, match="at least 16"):
        UdpArmLink(("127.0.0.1", 9), key=b"short")
    with pytest.raises(ArmLinkError, match="loopback"):
        ArmServer(arm, key=KEY, host="0.0.0.0")


# --------------------------------------------------------------------------- codec


FINITE = st.floats(allow_nan=False, allow_infinity=False, width=64)
NAMES = st.text(min_size=1, max_size=20)


@settings(max_examples=100, deadline=None)
@given(
    kind=st.sampled_from(["move_joints", "move_cartesian", "gripper", "stop"]),
    names=st.lists(NAMES, max_size=8),
    targets=st.lists(st.floats(width=64), max_size=8),
    stamp=st.integers(-(2**63), 2**63 - 1),
    sequence=st.integers(0, 2**62),
    width=st.floats(width=64),
    speed=FINITE,
    accepted=st.booleans(),
    pose=st.none() | st.tuples(FINITE, FINITE, FINITE, FINITE, FINITE, FINITE, FINITE, NAMES),
    instance=st.integers(0, 2**31),
)
def test_command_codec_round_trips(
    *,
    kind: str,
    names: list[str],
    targets: list[float],
    stamp: int,
    sequence: int,
    width: float,
    speed: float,
    accepted: bool,
    pose: tuple[float, float, float, float, float, float, float, str] | None,
    instance: int,
) -> None:
    command = ArmCommand(
        stamp_ns=stamp,
        sequence=sequence,
        kind=kind,  # type: ignore[arg-type]
        joint_names=tuple(names),
        target_rad=tuple(targets),
        pose_base=None if pose is None else Pose(pose[:3], pose[3:7], pose[7]),
        gripper_width_m=width,
        max_velocity_rad_s=speed,
        accepted=accepted,
        reason="why" if not accepted else "",
        instance_id=instance,
    )
    decoded = proto.decode_command(proto.encode_command(command))
    # NaN != NaN: compare the encodings (bit-exact floats) and the NaN-free fields.
    assert proto.encode_command(decoded) == proto.encode_command(command)
    assert dataclasses.replace(decoded, target_rad=(), gripper_width_m=0.0) == dataclasses.replace(
        command, target_rad=(), gripper_width_m=0.0
    )


@settings(max_examples=50, deadline=None)
@given(
    n=st.integers(0, 8),
    data=st.data(),
)
def test_state_codec_round_trips(n: int, data: st.DataObject) -> None:
    state = ArmState(
        stamp_ns=data.draw(st.integers(0, 2**62)),
        joint_names=tuple(data.draw(st.lists(NAMES, min_size=n, max_size=n))),
        position_rad=tuple(data.draw(st.lists(FINITE, min_size=n, max_size=n))),
        velocity_rad_s=tuple(data.draw(st.lists(FINITE, max_size=n))),
        gripper_width_m=data.draw(FINITE),
    )
    decoded = proto.decode_state(proto.encode_state(state))
    assert dataclasses.asdict(decoded) == dataclasses.asdict(state)  # ArmState compares by identity


@settings(max_examples=200, deadline=None)
@given(data=st.data())
def test_any_single_byte_change_is_rejected(data: st.DataObject) -> None:
    datagram = _datagram(proto.MSG_COMMAND, proto.encode_command(_move(HOME)), sequence=1)
    index = data.draw(st.integers(0, len(datagram) - 1))
    flip = data.draw(st.integers(1, 255))
    corrupted = bytearray(datagram)
    corrupted[index] ^= flip
    with pytest.raises(proto.ProtocolReject):
        proto.unpack(bytes(corrupted), key=KEY)
    assert proto.unpack(datagram, key=KEY).sequence == 1


def test_malformed_payloads_are_rejected() -> None:
    payload = proto.encode_command(_move(HOME))
    for broken in (payload[:10], payload + b"\0", b"\xff" * len(payload)):
        with pytest.raises(proto.ProtocolReject) as info:
            proto.decode_command(broken)
        assert info.value.reason == "malformed_payload"
    with pytest.raises(ArmLinkError, match="at most"):
        proto.pack(proto.MSG_COMMAND, client_id=1, epoch=1, sequence=1, payload=b"\0" * 1400, key=KEY)
    assert math.isnan(proto.decode_command(payload).gripper_width_m)

"""A simulated arm on a virtual clock, and the UDP server that lets the arm link drive it.

:class:`SimulatedArm` executes joint, Cartesian and gripper targets in the order they
come, each joint at most at ``min(command speed, URDF velocity limit)`` and all joints of
a move arriving together (a straight line in joint space). Time is virtual: the owner
calls :meth:`SimulatedArm.advance_to` (or :meth:`~SimulatedArm.step`) with integer
nanoseconds; nothing reads a clock, so a session recorded on the simulator is
byte-reproducible. States and ``/tf`` transforms are reported at ``rate_hz`` ticks.

:class:`ArmServer` binds a UDP socket (loopback unless told otherwise), checks every
datagram with :mod:`grasplog.recorder.arm_protocol` and the safety envelope, and hands
the commands that pass to the arm. Every rejected datagram is counted by reason.
"""

from __future__ import annotations

import collections
import ipaddress
import logging
import math
import secrets
import socket
import threading
from collections.abc import Sequence
from dataclasses import dataclass
from types import TracebackType

import numpy as np

from grasplog.errors import ArmLinkError
from grasplog.pipeline.kinematics import RobotModel, pose_matrix
from grasplog.pipeline.safety import SafetyEnvelope
from grasplog.recorder import arm_protocol as proto
from grasplog.types import ArmCommand, ArmState, FloatArray, Transform

__all__ = ["ArmServer", "SimulatedArm"]

_LOG = logging.getLogger("grasplog.recorder.sim_arm")


@dataclass(frozen=True, slots=True)
class _Target:
    kind: str  # "joints" or "gripper"
    q: FloatArray | None = None
    speed_rad_s: FloatArray | None = None
    width_m: float = math.nan


class SimulatedArm:
    """An arm that moves under velocity limits on a virtual time base.

    Args:
        robot: The arm model (limits, FK for ``/tf``, IK for Cartesian targets).
        rate_hz: Tick rate of :meth:`advance_to` and of the reported states.
        start_rad: Initial joint positions (rad); the robot's home when None.
        start_ns: Initial virtual time (ns).
        gripper_width_m: Initial gripper opening (m).
        gripper_speed_m_s: Gripper opening/closing speed (m/s).
        envelope: Safety checks applied to every submitted command; the robot's default
            envelope when None.
    """

    def __init__(
        self,
        robot: RobotModel,
        *,
        rate_hz: float = 100.0,
        start_rad: Sequence[float] | None = None,
        start_ns: int = 0,
        gripper_width_m: float = 0.0,
        gripper_speed_m_s: float = 0.1,
        envelope: SafetyEnvelope | None = None,
    ) -> None:
        if not math.isfinite(rate_hz) or rate_hz <= 0:
            msg = f"rate_hz must be a positive number, got {rate_hz}"
            raise ArmLinkError(msg)
        if not math.isfinite(gripper_speed_m_s) or gripper_speed_m_s <= 0:
            msg = f"gripper_speed_m_s must be a positive number, got {gripper_speed_m_s}"
            raise ArmLinkError(msg)
        self.robot = robot
        self.period_ns = round(1e9 / rate_hz)
        q0 = np.asarray(robot.home_rad if start_rad is None else start_rad, dtype=np.float64)
        if not robot.within_limits(q0):
            msg = f"start_rad {tuple(q0.tolist())} is outside the {robot.name}'s joint limits"
            raise ArmLinkError(msg)
        self.envelope = envelope if envelope is not None else SafetyEnvelope(robot)
        self._q = q0.copy()
        self._v = np.zeros_like(q0)
        self._gripper_m = float(gripper_width_m)
        self._gripper_speed = float(gripper_speed_m_s)
        self._vmax = np.asarray(robot.velocity_limit_rad_s, dtype=np.float64)
        self._queue: collections.deque[_Target] = collections.deque()
        self._now_ns = int(start_ns)
        self._lock = threading.RLock()
        #: Commands executed (queued) and refused so far.
        self.executed = 0
        self.refused = 0

    # ------------------------------------------------------------------ commands

    @property
    def now_ns(self) -> int:
        """The arm's virtual time (ns)."""
        return self._now_ns

    @property
    def idle(self) -> bool:
        """True when no target is pending."""
        with self._lock:
            return not self._queue

    def submit(self, command: ArmCommand) -> str:
        """Queue a command; returns ``""`` when accepted, else why it was refused."""
        with self._lock:
            reason = self._submit(command)
            if reason:
                self.refused += 1
                _LOG.warning(
                    "simulated arm refused %s command %d: %s", command.kind, command.sequence, reason
                )
            else:
                self.executed += 1
            return reason

    def _submit(self, command: ArmCommand) -> str:
        if not command.accepted:
            return f"the command was refused upstream: {command.reason or 'no reason given'}"
        reason = self.envelope.check_command(command)
        if reason:
            return reason
        if command.kind == "stop":
            self._queue.clear()
            self._v[:] = 0.0
            return ""
        if command.kind == "gripper":
            self._queue.append(_Target("gripper", width_m=command.gripper_width_m))
            return ""
        speed = np.minimum(self._vmax, command.max_velocity_rad_s)
        if command.kind == "move_joints":
            q = np.asarray(command.target_rad, dtype=np.float64)
        else:
            assert command.pose_base is not None  # checked by the envelope
            T = pose_matrix(command.pose_base.position_m, command.pose_base.orientation_xyzw)
            result = self.robot.ik(T, q0=self._last_joint_target(), max_iterations=200)
            if not result.converged:
                return f"no IK solution for the Cartesian target (position error {result.position_error_m:.4f} m)"
            q = np.asarray(result.q, dtype=np.float64)
            reason = self.envelope.check_joints(self.robot.joint_names, tuple(float(v) for v in q))
            if reason:
                return reason
        self._queue.append(_Target("joints", q=q, speed_rad_s=speed))
        return ""

    def _last_joint_target(self) -> FloatArray:
        for target in reversed(self._queue):
            if target.q is not None:
                return target.q
        return self._q.copy()

    # ------------------------------------------------------------------ time

    def step(self, dt_ns: int) -> ArmState:
        """Advance the virtual time by ``dt_ns`` in one integration step; the new state."""
        if dt_ns < 0:
            msg = f"virtual time only moves forward; got a step of {dt_ns} ns"
            raise ArmLinkError(msg)
        with self._lock:
            self._integrate(dt_ns * 1e-9)
            self._now_ns += dt_ns
            return self.state()

    def advance_to(self, t_ns: int) -> tuple[ArmState, ...]:
        """Run ticks of ``1/rate_hz`` until ``t_ns``; the state at every tick passed."""
        states: list[ArmState] = []
        with self._lock:
            if t_ns < self._now_ns:
                msg = f"virtual time only moves forward; the arm is at {self._now_ns} ns, asked for {t_ns} ns"
                raise ArmLinkError(msg)
            while self._now_ns < t_ns:
                next_tick = (self._now_ns // self.period_ns + 1) * self.period_ns
                dt = min(next_tick, t_ns) - self._now_ns
                self._integrate(dt * 1e-9)
                self._now_ns += dt
                if self._now_ns == next_tick:
                    states.append(self.state())
        return tuple(states)

    def _integrate(self, dt_s: float) -> None:
        remaining = dt_s
        self._v[:] = 0.0
        while remaining > 0.0 and self._queue:
            target = self._queue[0]
            if target.kind == "gripper":
                delta = target.width_m - self._gripper_m
                needed = abs(delta) / self._gripper_speed
                if needed <= remaining:
                    self._gripper_m = target.width_m
                    self._queue.popleft()
                    remaining -= needed
                else:
                    self._gripper_m += math.copysign(self._gripper_speed * remaining, delta)
                    remaining = 0.0
                continue
            assert target.q is not None
            assert target.speed_rad_s is not None
            delta_q = target.q - self._q
            needed = float(np.max(np.abs(delta_q) / target.speed_rad_s))
            if needed <= remaining:
                self._q = target.q.copy()
                self._queue.popleft()
                remaining -= needed
                if needed > 0:
                    self._v = delta_q / needed
            else:
                self._v = delta_q / needed
                self._q = self._q + self._v * remaining
                remaining = 0.0

    # ------------------------------------------------------------------ reports

    def state(self, stamp_ns: int | None = None) -> ArmState:
        """The joint state (and gripper opening), stamped ``stamp_ns`` (the virtual now by default)."""
        with self._lock:
            return ArmState(
                stamp_ns=self._now_ns if stamp_ns is None else int(stamp_ns),
                joint_names=self.robot.joint_names,
                position_rad=tuple(float(v) for v in self._q),
                velocity_rad_s=tuple(float(v) for v in self._v),
                gripper_width_m=self._gripper_m,
            )

    def tf(self, stamp_ns: int | None = None) -> tuple[Transform, ...]:
        """``T_parent_from_child`` of every moving joint, for ``/tf``."""
        return self._edges(stamp_ns, moving=True)

    def tf_static(self, stamp_ns: int | None = None) -> tuple[Transform, ...]:
        """``T_parent_from_child`` of every fixed joint, for ``/tf_static``."""
        return self._edges(stamp_ns, moving=False)

    def _edges(self, stamp_ns: int | None, *, moving: bool) -> tuple[Transform, ...]:
        with self._lock:
            stamp = self._now_ns if stamp_ns is None else int(stamp_ns)
            q = self._q.copy()
        return tuple(
            Transform(stamp_ns=stamp, parent_frame=edge.parent, child_frame=edge.child, matrix=T)
            for edge, T in self.robot.edge_transforms(q)
            if (edge.joint_type != "fixed") == moving
        )


class ArmServer:
    """A UDP server on loopback driving a :class:`SimulatedArm` (a daemon thread).

    Args:
        arm: The arm to drive.
        host: Address to bind; loopback unless ``allow_remote``.
        port: UDP port (0 = any free port; see :attr:`address`).
        key: Shared HMAC key (≥ 16 bytes).
        allow_remote: Permit a non-loopback ``host``.
        epoch: Session number sent in WELCOME; random when None.
    """

    def __init__(
        self,
        arm: SimulatedArm,
        *,
        host: str = "127.0.0.1",
        port: int = 0,
        key: bytes,
        allow_remote: bool = False,
        epoch: int | None = None,
    ) -> None:
        self._key = proto.check_key(key)
        try:
            loopback = ipaddress.ip_address(host).is_loopback
        except ValueError:
            loopback = host == "localhost"
        if not loopback and not allow_remote:
            msg = f"the simulated arm server binds to loopback unless allow_remote=True; got host {host!r}"
            raise ArmLinkError(msg)
        self.arm = arm
        self.epoch = secrets.randbits(63) + 1 if epoch is None else int(epoch)
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            self._sock.bind((host, port))
        except OSError as err:
            self._sock.close()
            msg = f"cannot bind the arm server to {host}:{port}: {err}; pick another port or port=0"
            raise ArmLinkError(msg) from err
        self._sock.settimeout(0.05)
        self._lock = threading.Lock()
        self._rejected: collections.Counter[str] = collections.Counter()
        self._clients: dict[int, tuple[int, bytes]] = {}
        self.received = 0
        self.acknowledged = 0
        self._closed = threading.Event()
        self._thread = threading.Thread(target=self._serve, name="grasplog-arm-server", daemon=True)
        self._thread.start()

    @property
    def address(self) -> tuple[str, int]:
        """``(host, port)`` the server listens on."""
        host, port = self._sock.getsockname()[:2]
        return str(host), int(port)

    @property
    def rejected(self) -> dict[str, int]:
        """Rejected datagrams by reason (:data:`~grasplog.recorder.arm_protocol.REJECT_REASONS`)."""
        with self._lock:
            return dict(self._rejected)

    def close(self) -> None:
        """Stop the thread and release the socket (idempotent)."""
        self._closed.set()
        if self._thread.is_alive():
            self._thread.join(timeout=2.0)
        self._sock.close()

    def __enter__(self) -> ArmServer:
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.close()

    # ------------------------------------------------------------------ serving

    def _serve(self) -> None:
        while not self._closed.is_set():
            try:
                data, peer = self._sock.recvfrom(proto.MAX_DATAGRAM_BYTES + 1)
            except TimeoutError:
                continue
            except OSError:
                if self._closed.is_set():
                    return
                continue
            reply = self.handle(data)
            if reply is not None:
                try:
                    self._sock.sendto(reply, peer)
                except OSError as err:
                    _LOG.warning("arm server could not reply to %s: %s", peer, err)

    def _reject(self, reason: str) -> None:
        with self._lock:
            self._rejected[reason] += 1

    def handle(self, data: bytes) -> bytes | None:
        """Check one datagram and act on it; the reply to send, or None (no reply)."""
        with self._lock:
            self.received += 1
        try:
            dgram = proto.unpack(data, key=self._key)
        except proto.ProtocolReject as reject:
            self._reject(reject.reason)
            return None
        if dgram.msg_type not in proto.REQUEST_TYPES:
            self._reject("unknown_type")
            return None

        def reply(msg_type: int, payload: bytes) -> bytes:
            return proto.pack(
                msg_type,
                client_id=dgram.client_id,
                epoch=self.epoch,
                sequence=dgram.sequence,
                payload=payload,
                key=self._key,
            )

        if dgram.msg_type == proto.MSG_HELLO:
            return reply(proto.MSG_WELCOME, b"")
        if dgram.epoch != self.epoch:
            self._reject("stale_epoch")
            return reply(proto.MSG_ACK, proto.encode_ack(1, "stale epoch: say HELLO again"))
        last = self._clients.get(dgram.client_id)
        if last is not None and dgram.sequence == last[0]:
            self._reject("duplicate")
            return last[1]  # the retransmitted request's reply, nothing executed again
        if last is not None and dgram.sequence < last[0]:
            self._reject("out_of_order")
            return reply(proto.MSG_ACK, proto.encode_ack(2, f"sequence {dgram.sequence} after {last[0]}"))
        if dgram.msg_type == proto.MSG_STATE_REQUEST:
            out = reply(proto.MSG_STATE, proto.encode_state(self.arm.state()))
        else:
            out = reply(proto.MSG_ACK, self._command_ack(dgram.payload))
        self._clients[dgram.client_id] = (dgram.sequence, out)
        return out

    def _command_ack(self, payload: bytes) -> bytes:
        try:
            command = proto.decode_command(payload)
        except proto.ProtocolReject as reject:
            self._reject(reject.reason)
            return proto.encode_ack(3, str(reject))
        if not command.accepted:
            self._reject("refused_upstream")
            return proto.encode_ack(4, "the command was refused by the safety envelope upstream")
        reason = self.arm.submit(command)
        if reason:
            self._reject("unsafe")
            return proto.encode_ack(5, reason)
        with self._lock:
            self.acknowledged += 1
        return proto.encode_ack(0)

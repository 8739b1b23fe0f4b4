"""The UDP arm link: sends the pipeline's accepted ``ArmCommand``s and reads the arm's state.

:class:`UdpArmLink` implements :class:`grasplog.types.ArmLink` over the datagram format
of :mod:`grasplog.recorder.arm_protocol`. It learns the server's epoch with a HELLO,
numbers every request, retransmits the same datagram (same sequence: the server
answers a retransmission from its cache and never executes it twice) until a reply
comes or ``retries`` are spent, and then raises :class:`~grasplog.errors.ArmLinkError`.
Replies that fail a check are counted in :attr:`UdpArmLink.ignored` and skipped.

Timeouts use the monotonic clock: they bound waiting on the network and never reach
recorded data.
"""

from __future__ import annotations

import collections
import secrets
import socket
import threading
import time
from types import TracebackType

from grasplog.errors import ArmLinkError
from grasplog.recorder import arm_protocol as proto
from grasplog.types import ArmCommand, ArmState

__all__ = ["UdpArmLink"]

_NAMES = {proto.MSG_HELLO: "HELLO", proto.MSG_COMMAND: "COMMAND", proto.MSG_STATE_REQUEST: "STATE_REQUEST"}


class UdpArmLink:
    """Client side of the arm link.

    Args:
        address: ``(host, port)`` of the arm server.
        key: Shared HMAC key (≥ 16 bytes), the same as the server's.
        timeout_s: How long to wait for each reply (s).
        retries: Retransmissions after the first try.
        client_id: This client's id (u32); random when None.
    """

    def __init__(
        self,
        address: tuple[str, int],
        *,
        key: bytes,
        timeout_s: float = 0.5,
        retries: int = 3,
        client_id: int | None = None,
    ) -> None:
        self._key = proto.check_key(key)
        if not timeout_s > 0 or retries < 0:
            msg = f"timeout_s must be > 0 and retries >= 0, got {timeout_s} and {retries}"
            raise ArmLinkError(msg)
        self.address = (str(address[0]), int(address[1]))
        self.timeout_s = float(timeout_s)
        self.retries = int(retries)
        self.client_id = secrets.randbits(32) if client_id is None else int(client_id) & 0xFFFFFFFF
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            self._sock.connect(self.address)
        except OSError as err:
            self._sock.close()
            msg = f"cannot reach the arm at {self.address[0]}:{self.address[1]}: {err}"
            raise ArmLinkError(msg) from err
        self._lock = threading.Lock()
        self._sequence = 0
        self._epoch: int | None = None
        self._closed = False
        #: Replies skipped, by reason (bad HMAC, wrong sequence, ...).
        self.ignored: collections.Counter[str] = collections.Counter()
        #: ``(status name, reason)`` of the last command's acknowledgement.
        self.last_ack: tuple[str, str] = ("", "")

    # ------------------------------------------------------------------ ArmLink

    def send(self, command: ArmCommand) -> bool:
        """Send one command; True when the arm acknowledged and accepted it.

        False when the arm answered but refused it (:attr:`last_ack` says why). Raises
        :class:`ArmLinkError` on timeout, on a command the safety envelope refused
        (``accepted=False``: the recorder must not send those) or after :meth:`close`.
        """
        if not command.accepted:
            msg = f"command {command.sequence} was refused by the safety envelope ({command.reason}); send only accepted commands"
            raise ArmLinkError(msg)
        payload = proto.encode_command(command)
        with self._lock:
            self._check_open()
            reply = self._exchange(proto.MSG_COMMAND, payload, proto.MSG_ACK)
            status, reason = proto.decode_ack(reply.payload)
            self.last_ack = (proto.ACK_STATUS[status], reason)
            return status == 0

    def state(self) -> ArmState | None:
        """The arm's latest state; None after :meth:`close`. Raises ArmLinkError on timeout."""
        with self._lock:
            if self._closed:
                return None
            reply = self._exchange(proto.MSG_STATE_REQUEST, b"", proto.MSG_STATE)
            return proto.decode_state(reply.payload)

    def close(self) -> None:
        """Release the socket (idempotent)."""
        with self._lock:
            self._closed = True
            self._sock.close()

    def __enter__(self) -> UdpArmLink:
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.close()

    # ------------------------------------------------------------------ internals

    def _check_open(self) -> None:
        if self._closed:
            msg = "the arm link is closed; open a new UdpArmLink"
            raise ArmLinkError(msg)

    def _exchange(self, msg_type: int, payload: bytes, expected: int) -> proto.Datagram:
        """A request and its reply, re-saying HELLO once when the server's epoch changed."""
        for _ in range(2):
            if self._epoch is None:
                welcome = self._request(proto.MSG_HELLO, b"")
                if welcome.msg_type != proto.MSG_WELCOME:
                    msg = f"the arm at {self._where()} answered HELLO with type 0x{welcome.msg_type:02x}, expected WELCOME"
                    raise ArmLinkError(msg)
                self._epoch = welcome.epoch
            reply = self._request(msg_type, payload)
            if reply.msg_type == proto.MSG_ACK:
                status, reason = proto.decode_ack(reply.payload)
                if proto.ACK_STATUS[status] == "stale_epoch":
                    self._epoch = None
                    continue
            if reply.msg_type == expected:
                return reply
            if reply.msg_type == proto.MSG_ACK:
                msg = f"the arm at {self._where()} refused {_NAMES[msg_type]}: {proto.ACK_STATUS[status]} {reason}".rstrip()
                raise ArmLinkError(msg)
            msg = f"the arm at {self._where()} answered {_NAMES[msg_type]} with type 0x{reply.msg_type:02x}"
            raise ArmLinkError(msg)
        msg = f"the arm at {self._where()} keeps changing its epoch; is more than one server on that port?"
        raise ArmLinkError(msg)

    def _request(self, msg_type: int, payload: bytes) -> proto.Datagram:
        self._sequence += 1
        sequence = self._sequence
        datagram = proto.pack(
            msg_type,
            client_id=self.client_id,
            epoch=self._epoch or 0,
            sequence=sequence,
            payload=payload,
            key=self._key,
        )
        errors: list[str] = []
        for _ in range(self.retries + 1):
            try:
                self._sock.send(datagram)
            except OSError as err:
                errors.append(str(err))
                continue
            reply = self._await_reply(sequence, errors)
            if reply is not None:
                return reply
        detail = f" ({errors[-1]})" if errors else ""
        msg = (
            f"the arm at {self._where()} did not answer {_NAMES[msg_type]} #{sequence} within "
            f"{self.timeout_s} s on {self.retries + 1} tries{detail}; is the arm server running, "
            "and does it use the same key?"
        )
        raise ArmLinkError(msg)

    def _await_reply(self, sequence: int, errors: list[str]) -> proto.Datagram | None:
        deadline = time.monotonic() + self.timeout_s
        while True:
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                return None
            self._sock.settimeout(remaining)
            try:
                data = self._sock.recv(proto.MAX_DATAGRAM_BYTES + 1)
            except TimeoutError:
                return None
            except OSError as err:  # ICMP port unreachable on a connected socket
                errors.append(str(err))
                time.sleep(min(remaining, 0.01))
                continue
            try:
                reply = proto.unpack(data, key=self._key)
            except proto.ProtocolReject as reject:
                self.ignored[reject.reason] += 1
                continue
            if reply.msg_type not in proto.REPLY_TYPES or reply.client_id != self.client_id:
                self.ignored["not_for_us"] += 1
                continue
            if reply.sequence != sequence:
                self.ignored["stale_reply"] += 1
                continue
            return reply

    def _where(self) -> str:
        return f"{self.address[0]}:{self.address[1]}"

"""grasplog.recorder: the session writer, its clocks and the session metadata."""

from __future__ import annotations

from grasplog.recorder.arm_link import UdpArmLink
from grasplog.recorder.clock import Clock, MonotonicClock, VirtualClock
from grasplog.recorder.metadata import SessionInfo
from grasplog.recorder.sim_arm import ArmServer, SimulatedArm
from grasplog.recorder.writer import DEFAULT_TOPIC_COMPRESSION, Compression, SessionWriter, WriteSummary

__all__ = [
    "DEFAULT_TOPIC_COMPRESSION",
    "ArmServer",
    "Clock",
    "Compression",
    "MonotonicClock",
    "SessionInfo",
    "SessionWriter",
    "SimulatedArm",
    "UdpArmLink",
    "VirtualClock",
    "WriteSummary",
]

"""Pairing by topic and header stamp, with stamps read from the CDR bytes."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from grasplog import topics
from grasplog.replay.pairing import header_stamp_ns, index_messages, pair_topic
from grasplog.types import ArmCommand, ArmState, ColorImage, Event, GraspArray, Transform

stamps = st.integers(min_value=0, max_value=2**31 * 1_000_000_000 - 1)


@dataclass(frozen=True)
class Msg:
    topic: str
    msgtype: str
    log_time_ns: int
    data: bytes


def _msg(topic: str, value: object, log_ns: int = 0) -> Msg:
    return Msg(topic, topics.spec_for(topic).msgtype, log_ns, bytes(topics.encode(topic, value)))


@settings(deadline=None, max_examples=60)
@given(stamps)
def test_the_stamp_read_from_bytes_is_the_header_stamp(stamp: int) -> None:
    values = {
        topics.COLOR_IMAGE: ColorImage(stamp_ns=stamp, pixels=np.zeros((2, 3, 3), np.uint8)),
        topics.JOINT_STATES: ArmState(stamp_ns=stamp, joint_names=("a",), position_rad=(0.5,)),
        topics.GRASP_CANDIDATES: GraspArray(stamp_ns=stamp),
        topics.ARM_COMMAND: ArmCommand(stamp_ns=stamp, sequence=3, kind="stop"),
        topics.EVENTS: Event(stamp_ns=stamp, kind="note", text="x"),
        topics.TF: (Transform(stamp, "world", "camera", np.eye(4)),),
    }
    for topic, value in values.items():
        m = _msg(topic, value)
        assert header_stamp_ns(m.msgtype, m.data) == stamp, topic


def test_messages_without_a_header_use_their_log_time() -> None:
    m = _msg(topics.ROBOT_DESCRIPTION, "<robot/>", log_ns=42)
    assert header_stamp_ns(m.msgtype, m.data) is None
    assert header_stamp_ns("tf2_msgs/msg/TFMessage", _msg(topics.TF, ()).data) is None
    (indexed,) = index_messages([m])[topics.ROBOT_DESCRIPTION]
    assert indexed.key.stamp_ns == 42


@settings(deadline=None, max_examples=60)
@given(st.lists(st.integers(0, 5), min_size=1, max_size=12), st.integers(0, 11))
def test_pairing_by_stamp_and_occurrence(stamp_list: list[int], drop: int) -> None:
    golden = [
        _msg(topics.ARM_COMMAND, ArmCommand(stamp_ns=s, sequence=i, kind="stop"), i)
        for i, s in enumerate(stamp_list)
    ]
    candidate = [m for i, m in enumerate(golden) if i != drop]
    index_g, index_c = index_messages(golden), index_messages(candidate)
    pairs = pair_topic(topics.ARM_COMMAND, index_g[topics.ARM_COMMAND], index_c.get(topics.ARM_COMMAND, []))
    assert len(pairs.matched) + len(pairs.missing) == len(golden)
    assert len(pairs.missing) == (1 if drop < len(golden) else 0)
    assert not pairs.extra
    for g, c in pairs.matched:
        assert g.key == c.key
    # pairs of a stamp pair in log order: the k-th with the k-th
    keys = [k.key for k in index_g[topics.ARM_COMMAND]]
    assert len(set(keys)) == len(keys)

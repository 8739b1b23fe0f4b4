"""Which grasplog topic a bag topic becomes on import: explicit map, exact name, defaults.

A bag topic is *mapped* to a grasplog topic (DESIGN.md §4) when its type is the one the
catalogue expects and its content fits (an ``Image`` becomes colour only as rgb8/bgr8,
depth only as 16UC1/32FC1/mono16); otherwise it is *copied* through under its own name
(*renamed* under :data:`RENAME_PREFIX` when that name is a grasplog topic of another
type or content), or *skipped* on request. Each grasplog topic takes one source: an
explicit ``topic_map`` entry first, then a bag topic already named like the catalogue,
then the defaults of :func:`default_destination`; a camera_info source from the same
camera namespace as the chosen image wins over others.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Final, Literal

from grasplog import topics as catalogue
from grasplog.errors import InputError, TopicError

__all__ = [
    "COLOR_ENCODINGS",
    "DEPTH_ENCODINGS",
    "GRASPLOG_DIAGNOSTICS",
    "RENAME_PREFIX",
    "TYPE_ALIASES",
    "Action",
    "BagTopic",
    "TopicPlan",
    "UnmappedPolicy",
    "default_destination",
    "plan_topics",
]

Action = Literal["mapped", "copied", "renamed", "skipped", "empty"]
UnmappedPolicy = Literal["copy", "skip"]

#: Prefix of a copied topic whose own name is a grasplog topic it does not fit.
RENAME_PREFIX: Final = "/bag"
COLOR_ENCODINGS: Final = frozenset({"rgb8", "bgr8"})
DEPTH_ENCODINGS: Final = frozenset({"16UC1", "32FC1", "mono16"})
#: Bag types with the wire layout of a catalogue type under another name.
TYPE_ALIASES: Final[Mapping[str, str]] = {"tf/msg/tfMessage": "tf2_msgs/msg/TFMessage"}
#: Hint of a DiagnosticArray whose first message holds grasplog's recorder status.
GRASPLOG_DIAGNOSTICS: Final = "grasplog"

_IMAGE: Final = "sensor_msgs/msg/Image"
_COMPRESSED: Final = "sensor_msgs/msg/CompressedImage"
_INFO: Final = "sensor_msgs/msg/CameraInfo"
_TIER_EXPLICIT, _TIER_EXACT, _TIER_DEFAULT = 0, 1, 2


@dataclass(frozen=True, slots=True)
class BagTopic:
    """One topic of a bag as the planner sees it.

    Attributes:
        name: Topic name in the bag.
        msgtype: ROS 2 style type name (``sensor_msgs/msg/Image``); '' when the topic's
            connections disagree on it.
        count: Messages on the topic.
        hint: What the first message says about its content: an Image's encoding, a
            CompressedImage's format, ``grasplog`` for grasplog's DiagnosticArray.
    """

    name: str
    msgtype: str
    count: int
    hint: str = ""


@dataclass(frozen=True, slots=True)
class TopicPlan:
    """What import does with one bag topic.

    Attributes:
        source: Topic name in the bag.
        msgtype: Its type in the bag.
        destination: Topic name in the session ('' when skipped or empty).
        action: ``mapped`` to a grasplog topic, ``copied`` under its own (or the mapped)
            name, ``renamed`` under :data:`RENAME_PREFIX`, ``skipped``, or ``empty``.
        reason: Why a topic is not mapped, in a few words.
    """

    source: str
    msgtype: str
    destination: str
    action: Action
    reason: str = ""


def _is_catalogue(name: str) -> bool:
    try:
        catalogue.spec_for(name)
    except TopicError:
        return False
    return True


def _fits(destination: str, topic: BagTopic) -> bool:
    """True when ``topic``'s type and content are what ``destination`` carries."""
    spec = catalogue.spec_for(destination)
    if TYPE_ALIASES.get(topic.msgtype, topic.msgtype) != spec.msgtype:
        return False
    mirror = destination.startswith(catalogue.GROUND_TRUTH_PREFIX + "/")
    base = destination.removeprefix(catalogue.GROUND_TRUTH_PREFIX) if mirror else destination
    if spec.msgtype == _IMAGE:
        if base in (catalogue.COLOR_IMAGE, catalogue.BACKGROUND):
            return topic.hint in COLOR_ENCODINGS
        if base == catalogue.DEPTH_IMAGE:
            return topic.hint in DEPTH_ENCODINGS
        return topic.hint == "mono16"
    if spec.msgtype == _COMPRESSED:
        fmt = topic.hint.lower()
        return ("jpeg" in fmt or "png" in fmt) and "compresseddepth" not in fmt
    if base == catalogue.DIAGNOSTICS:
        return topic.hint == GRASPLOG_DIAGNOSTICS
    return True


def default_destination(topic: BagTopic) -> str:
    """The grasplog topic common driver names map to, or '' (see the module docstring).

    ``…/rgb|color/…/camera_info`` → colour camera_info, ``…/depth…/camera_info`` →
    depth camera_info, ``…/rgb|color/image*`` (rgb8/bgr8) → colour image and its
    ``…/compressed`` (jpeg/png) → compressed colour, ``…/depth…/image*`` (16UC1/32FC1/
    mono16) → depth image, ``…/tf``, ``…/tf_static``, ``…/joint_states``,
    ``…/robot_description`` by type.
    """
    parts = [p for p in topic.name.lower().split("/") if p]
    if not parts:
        return ""
    last, path = parts[-1], parts[:-1]
    if last == "compressed" and path:
        last, path = path[-1], path[:-1]
    depth = any(p.startswith(("depth", "aligned_depth")) for p in path)
    color = not depth and any(p.startswith(("rgb", "color", "colour")) for p in path)
    msgtype = TYPE_ALIASES.get(topic.msgtype, topic.msgtype)
    candidates: tuple[str, ...] = ()
    if msgtype == _INFO and last == "camera_info":
        candidates = (catalogue.DEPTH_INFO,) if depth else (catalogue.COLOR_INFO,) if color else ()
    elif msgtype == _IMAGE and last.startswith("image"):
        candidates = (catalogue.DEPTH_IMAGE,) if depth else (catalogue.COLOR_IMAGE,) if color else ()
    elif msgtype == _COMPRESSED and topic.name.endswith("/compressed") and last.startswith("image"):
        candidates = (catalogue.COLOR_COMPRESSED,) if color else ()
    else:
        by_last = {
            "tf": catalogue.TF,
            "tf_static": catalogue.TF_STATIC,
            "joint_states": catalogue.JOINT_STATES,
            "robot_description": catalogue.ROBOT_DESCRIPTION,
        }
        if last in by_last:
            candidates = (by_last[last],)
    return next((c for c in candidates if _fits(c, topic)), "")


def _namespace(name: str) -> str:
    parts = [p for p in name.split("/") if p]
    if parts and parts[-1] == "compressed":
        parts = parts[:-1]
    return "/".join(parts[:-1])


def _check_map(
    topic_map: Mapping[str, str], by_name: Mapping[str, BagTopic], all_names: Sequence[str]
) -> None:
    seen: dict[str, str] = {}
    for src, dst in topic_map.items():
        if src not in by_name:
            msg = f"--map names {src!r}, which is not among the bag's selected topics {sorted(all_names)}; check the spelling"
            raise InputError(msg)
        if not dst.startswith("/") or dst.endswith("/") or "//" in dst:
            msg = f"--map {src}={dst}: the destination must be a topic name like /camera/color/image_raw"
            raise InputError(msg)
        if dst in seen:
            msg = f"--map sends both {seen[dst]} and {src} to {dst}; a topic takes one source"
            raise InputError(msg)
        seen[dst] = src
        topic = by_name[src]
        if _is_catalogue(dst) and topic.count and not _fits(dst, topic):
            spec = catalogue.spec_for(dst)
            what = f" with {topic.hint!r} content" if topic.hint else ""
            msg = f"--map {src}={dst}: {dst} carries {spec.msgtype}, the bag's {src} is {topic.msgtype}{what}; map it to a topic outside the grasplog catalogue instead"
            raise InputError(msg)


def plan_topics(
    bag_topics: Sequence[BagTopic],
    *,
    topic_map: Mapping[str, str] | None = None,
    unmapped: UnmappedPolicy = "copy",
) -> dict[str, TopicPlan]:
    """Decide every topic's destination (see the module docstring), by source name.

    Raises InputError for a ``topic_map`` entry naming an absent topic, a destination of
    the wrong type, or two sources for one destination.
    """
    if unmapped not in ("copy", "skip"):
        msg = f"unmapped topics are copied ('copy') or skipped ('skip'), got {unmapped!r}"
        raise InputError(msg)
    explicit = dict(topic_map or {})
    by_name = {t.name: t for t in bag_topics}
    _check_map(explicit, by_name, [t.name for t in bag_topics])

    # Candidates (tier, penalty, source) per grasplog destination.
    wanted: dict[str, list[tuple[int, str]]] = {}
    for t in bag_topics:
        if t.name in explicit or not t.count or not t.msgtype:
            continue
        if _is_catalogue(t.name) and _fits(t.name, t):
            wanted.setdefault(t.name, []).append((_TIER_EXACT, t.name))
        elif dst := default_destination(t):
            wanted.setdefault(dst, []).append((_TIER_DEFAULT, t.name))
    chosen: dict[str, str] = {dst: src for src, dst in explicit.items()}

    def pick(dst: str, namespaces: set[str]) -> None:
        if dst in chosen or dst not in wanted:
            return
        ranked = sorted((tier, _namespace(src) not in namespaces, src) for tier, src in wanted[dst])
        chosen[dst] = ranked[0][2]

    for dst in (catalogue.COLOR_IMAGE, catalogue.COLOR_COMPRESSED, catalogue.DEPTH_IMAGE):
        pick(dst, set())
    color_ns = {
        _namespace(chosen[d]) for d in (catalogue.COLOR_IMAGE, catalogue.COLOR_COMPRESSED) if d in chosen
    }
    pick(catalogue.COLOR_INFO, color_ns)
    pick(
        catalogue.DEPTH_INFO,
        {_namespace(chosen[catalogue.DEPTH_IMAGE])} if catalogue.DEPTH_IMAGE in chosen else set(),
    )
    for dst in sorted(wanted):
        pick(dst, set())
    source_to_dst = {src: dst for dst, src in chosen.items()}

    plans: dict[str, TopicPlan] = {}
    for t in bag_topics:
        dst = source_to_dst.get(t.name, "")
        if not t.msgtype:
            plans[t.name] = TopicPlan(
                t.name, t.msgtype, "", "skipped", "its connections carry different types"
            )
        elif not t.count:
            plans[t.name] = TopicPlan(t.name, t.msgtype, "", "empty", "no messages")
        elif dst and _is_catalogue(dst):
            plans[t.name] = TopicPlan(t.name, t.msgtype, dst, "mapped")
        elif dst:
            plans[t.name] = TopicPlan(t.name, t.msgtype, dst, "copied", "renamed by the topic map")
        else:
            reason = _unmapped_reason(t, chosen)
            if unmapped == "skip":
                plans[t.name] = TopicPlan(t.name, t.msgtype, "", "skipped", reason)
            elif _is_catalogue(t.name):
                plans[t.name] = TopicPlan(t.name, t.msgtype, RENAME_PREFIX + t.name, "renamed", reason)
            else:
                plans[t.name] = TopicPlan(t.name, t.msgtype, t.name, "copied", reason)
    _check_unique(plans)
    return plans


def _unmapped_reason(topic: BagTopic, chosen: Mapping[str, str]) -> str:
    if _is_catalogue(topic.name) and topic.name in chosen:
        return f"{topic.name} is taken by {chosen[topic.name]}"
    if _is_catalogue(topic.name):
        spec = catalogue.spec_for(topic.name)
        what = f" {topic.hint}" if topic.hint else ""
        return f"a grasplog topic carries {spec.msgtype}, not {topic.msgtype}{what}"
    dst = default_destination(topic)
    if dst and chosen.get(dst) != topic.name:
        return f"{dst} is taken by {chosen.get(dst, '')}"
    return "no grasplog topic for it"


def _check_unique(plans: Mapping[str, TopicPlan]) -> None:
    seen: dict[str, str] = {}
    for plan in plans.values():
        if not plan.destination:
            continue
        if plan.destination in seen:
            msg = f"both {seen[plan.destination]} and {plan.source} would be written to {plan.destination}; send one elsewhere with --map SRC=DST"
            raise InputError(msg)
        seen[plan.destination] = plan.source

"""``grasplog info``: what a session holds, like ``mcap info`` plus drops and metadata."""

from __future__ import annotations

import json
import os
import warnings
from typing import Any

from grasplog.replay.reader import SessionReader

__all__ = ["describe_session", "session_facts"]

_VALUE_WIDTH = 72


def session_facts(path: str | os.PathLike[str]) -> dict[str, Any]:
    """Everything ``describe_session`` prints, as plain data."""
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        reader = SessionReader(path, strict=False)
    with reader:
        health = reader.health()
        topics = reader.topics()
        facts: dict[str, Any] = {
            "path": os.fspath(path),
            "format_version": reader.format_version,
            "library": reader.library,
            "truncated": reader.truncated,
            "problems": list(reader.problems),
            "messages": reader.message_count,
            "chunks": reader.chunk_count,
            "compression": {
                (codec or "none"): {"chunks": n, "compressed_bytes": c, "uncompressed_bytes": u}
                for codec, (n, c, u) in reader.compression_stats().items()
            },
            "start_ns": reader.start_ns,
            "end_ns": reader.end_ns,
            "duration_s": (reader.end_ns - reader.start_ns) / 1e9,
            "topics": [
                {
                    "topic": t.name,
                    "msgtype": t.msgtype,
                    "count": t.count,
                    "rate_hz": round(t.rate_hz, 3),
                    "first_ns": t.first_ns,
                    "last_ns": t.last_ns,
                    "dropped": health[t.name].dropped if t.name in health else 0,
                    "gaps": health[t.name].gaps if t.name in health else 0,
                }
                for t in topics.values()
            ],
            "dropped_total": sum(h.dropped for h in health.values()),
            "metadata": reader.metadata(),
            "attachments": [
                {"name": a.name, "media_type": a.media_type, "bytes": len(a.data)}
                for a in reader.attachments()
            ],
        }
    facts["warnings"] = [str(w.message) for w in caught]
    return facts


def _short(text: str) -> str:
    one_line = text.replace("\n", " ")
    return one_line if len(one_line) <= _VALUE_WIDTH else one_line[: _VALUE_WIDTH - 1] + "…"


def describe_session(path: str | os.PathLike[str], *, as_json: bool = False) -> str:
    """A table of topics, types, counts, rates, drops, and the metadata, or JSON."""
    facts = session_facts(path)
    if as_json:
        return json.dumps(facts, indent=2, sort_keys=True)
    lines = [
        f"session:    {facts['path']}",
        f"format:     {facts['format_version'] or '(not a grasplog session)'}   library: {facts['library']}",
        f"messages:   {facts['messages']} in {facts['chunks']} chunks",
        f"duration:   {facts['duration_s']:.3f} s   ({facts['start_ns']} .. {facts['end_ns']} ns)",
        f"dropped:    {facts['dropped_total']}",
    ]
    if facts["truncated"] or facts["problems"]:
        lines.append(
            f"damaged:    {'; '.join(facts['problems'])}: run `grasplog recover SESSION -o OUT.mcap`"
        )
    for codec, c in facts["compression"].items():
        ratio = c["uncompressed_bytes"] / c["compressed_bytes"] if c["compressed_bytes"] else 1.0
        lines.append(
            f"chunks:     {codec:5s} {c['chunks']:6d} chunks, {c['compressed_bytes'] / 1e6:.2f} MB "
            f"({c['uncompressed_bytes'] / 1e6:.2f} MB raw, ×{ratio:.2f})"
        )
    lines.append("")
    rows = [("topic", "type", "count", "rate Hz", "dropped", "gaps")]
    rows.extend(
        (t["topic"], t["msgtype"], str(t["count"]), f"{t['rate_hz']:.2f}", str(t["dropped"]), str(t["gaps"]))
        for t in facts["topics"]
    )
    widths = [max(len(r[i]) for r in rows) for i in range(len(rows[0]))]
    for row in rows:
        cells = [row[0].ljust(widths[0]), row[1].ljust(widths[1])]
        cells.extend(row[i].rjust(widths[i]) for i in range(2, len(row)))
        lines.append("  ".join(cells).rstrip())
    lines.append("")
    lines.append("metadata:")
    for name, record in facts["metadata"].items():
        lines.append(f"  {name}")
        lines.extend(f"    {key}: {_short(value)}" for key, value in record.items())
    if facts["attachments"]:
        lines.append("attachments:")
        lines.extend(f"  {a['name']} ({a['media_type']}, {a['bytes']} bytes)" for a in facts["attachments"])
    return "\n".join(lines)

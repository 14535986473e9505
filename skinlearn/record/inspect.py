"""Read a session file back — finished, cut short by a crash, or damaged — summarise or repair it.

Reading is :mod:`skinlearn.record.reader`'s (one policy for damage: a damaged record costs
that record, a truncated file yields every complete record). :func:`report` is what
``skinlearn inspect`` prints (and ``--json`` emits); :func:`repair` writes what was read into
a new, finished and indexed file.
"""

from __future__ import annotations

import heapq
import itertools
import json
from pathlib import Path
from typing import Any

from mcap.writer import CompressionType, Writer

from skinlearn.record.reader import McapRead, SessionFileError, read_mcap
from skinlearn.record.schema import PROFILE

SessionFile = McapRead  # what reading a session file gives
__all__ = ["SessionFile", "SessionFileError", "read_session", "repair", "report"]


def read_session(path: str | Path) -> McapRead:
    """Read every intact record of ``path``; raise :class:`SessionFileError` if it holds no
    channel at all (or is missing, empty, not MCAP)."""
    src = read_mcap(path)
    if not src.channels:
        why = "; ".join(src.problems) or "empty"
        raise SessionFileError(f"{path}: no channels could be read ({why})")
    return src


def repair(path: str | Path, out: str | Path, src: McapRead | None = None) -> McapRead:
    """Write everything readable of ``path`` (already read: ``src``) into a new, finished
    file ``out``.

    Messages are written in log-time order (each channel's own order kept); a file that was
    not complete or had damage gets a ``repair`` metadata record saying what was lost."""
    src = src or read_session(path)
    with Path(out).open("wb") as f:
        w = Writer(f, compression=CompressionType.ZSTD)
        w.start(profile=PROFILE, library="skinlearn/repair")
        schema_ids = {
            sid: w.register_schema(s.name, s.encoding, s.data) for sid, s in src.schemas.items()
        }
        channel_ids = {
            cid: w.register_channel(
                c.topic, c.message_encoding, schema_ids.get(c.schema_id, 0), dict(c.metadata)
            )
            for cid, c in src.channels.items()
        }
        columns = [
            zip(
                s.log_ns.tolist(),
                s.publish_ns.tolist(),
                s.sequence.tolist(),
                s.data,
                itertools.repeat(channel_ids[cid]),
            )
            for cid, s in src.streams.items()
        ]
        for log, pub, seq, data, cid in heapq.merge(*columns, key=lambda m: m[0]):
            w.add_message(cid, log, data, pub, seq)
        for name, values in src.metadata.items():
            w.add_metadata(name, values)
        if not src.complete or src.damage:
            w.add_metadata(
                "repair",
                {
                    "source": str(path),
                    "complete": json.dumps(src.complete),
                    "ending": src.ending,
                    "damage": json.dumps([d.as_dict() for d in src.damage]),
                    "messages": str(src.message_count),
                },
            )
        for a in src.attachments:
            w.add_attachment(a.create_time, a.log_time, a.name, a.media_type, a.data)
        w.finish()
    return src


def report(src: McapRead) -> dict[str, Any]:
    """What ``skinlearn inspect`` says about a session file, as plain JSON-able values.

    ``messages``: kept, what the file's summary says were written (null without one) and
    lost (known: in damaged records; null where unknowable, e.g. the cut-short tail)."""
    stats = src.channel_stats()
    t0 = min((s.first_ns for s in stats.values()), default=0)
    skin = [m for _, _, m in src.decoded("/skin")]
    curv = [m for _, _, m in src.decoded("/curvature")]
    ticks = stats.get("/tick")
    known_lost = [d.messages for d in src.damage]
    if src.expected_messages is not None:
        lost: int | None = src.expected_messages - src.message_count
    else:
        lost = None if None in known_lost or src.ending else sum(n or 0 for n in known_lost)
    meta = src.session_metadata()
    keys = ("software", "git_commit", "start_time_utc", "rate_hz", "notes", "seed", "twin_seed")
    return {
        "file": str(src.path),
        "complete": src.complete,
        "ending": src.ending,
        "damage": [{**d.as_dict(), "text": d.describe(t0)} for d in src.damage],
        "messages": {
            "kept": src.message_count,
            "written": src.expected_messages,
            "lost": lost,
        },
        "topics": {
            s.topic: {
                "schema": s.schema,
                "messages": s.count,
                "rate_hz": round(s.rate_hz, 4),
                "span_s": round((s.last_ns - s.first_ns) * 1e-9, 6),
                "sequence_gaps": s.sequence_gaps,
            }
            for s in stats.values()
        },
        "duration_s": round((ticks.last_ns - ticks.first_ns) * 1e-9, 6) if ticks else 0.0,
        "skin_frames_lost": sum(
            (b["seq"] - a["seq"] - 1) % 65536 for a, b in itertools.pairwise(skin)
        ),
        "mocap_tracking_lost": sum(1 for c in curv if not c["valid"]),
        "mocap_frames": len(curv),
        "events": [
            f"{e['kind']}{' (' + e['message'] + ')' if e['message'] else ''}"
            for _, _, e in src.decoded("/events")
        ],
        "metadata": {k: meta[k] for k in keys if k in meta},
        "summary": src.summary(),
        "attachments": [a.name for a in src.attachments],
    }

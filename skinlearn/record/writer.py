"""One session file: an MCAP writer that registers skinlearn's channels and stays recoverable.

The writer flushes the open chunk at least every ``flush_interval_s`` of wall time (mcap's
``Writer.flush``), so a recorder killed with SIGKILL leaves a file whose complete chunks —
everything older than about that interval — a non-seeking reader recovers
(:func:`skinlearn.record.inspect.read_session`, ``repair``).
"""

from __future__ import annotations

import contextlib
import json
import time
from collections.abc import Callable
from pathlib import Path
from typing import IO, Any

from mcap.writer import CompressionType, Writer

from skinlearn.record.schema import FORMAT_VERSION, PROFILE, TOPICS, Topic, pose_topic


class SessionWriter:
    """Writes messages by topic name; call :meth:`close` to finish the file.

    Registers the recording topics, a pose topic per body in ``pose_bodies``, and
    ``extra_topics`` (e.g. the controller's); :attr:`topics` lists them. ``tap``, when set,
    gets every message after it was written (the live view, :mod:`skinlearn.record.live`)."""

    def __init__(
        self,
        path: str | Path,
        channel_metadata: dict[str, dict[str, str]] | None = None,
        pose_bodies: tuple[str, ...] = (),
        flush_interval_s: float = 0.5,
        extra_topics: tuple[Topic, ...] = (),
    ) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._file: IO[bytes] = self.path.open("wb")
        self._finished = False
        self._writer = Writer(self._file, chunk_size=1 << 20, compression=CompressionType.ZSTD)
        self._writer.start(profile=PROFILE, library=f"skinlearn/{FORMAT_VERSION}")
        self._channels: dict[str, int] = {}
        self._sequence: dict[str, int] = {}
        self.flush_interval_s = flush_interval_s
        self._last_flush = time.monotonic()
        self.messages = 0
        self.topics: list[Topic] = []
        self.tap: Callable[[str, int, bytes, int | None], None] | None = None
        metadata = channel_metadata or {}
        for topic in (*TOPICS, *(pose_topic(b) for b in pose_bodies), *extra_topics):
            self._register(topic, metadata.get(topic.name, {}))
        self.flush()  # schemas and channels on disk before the first message

    def _register(self, topic: Topic, metadata: dict[str, str]) -> None:
        schema_id = self._writer.register_schema(
            name=topic.schema_name, encoding="jsonschema", data=json.dumps(topic.schema).encode()
        )
        self._channels[topic.name] = self._writer.register_channel(
            topic=topic.name, message_encoding="json", schema_id=schema_id, metadata=metadata
        )
        self._sequence[topic.name] = 0
        self.topics.append(topic)

    def write(
        self, topic: str, log_time_ns: int, data: bytes, publish_time_ns: int | None = None
    ) -> None:
        seq = self._sequence[topic]
        self._sequence[topic] = seq + 1
        self._writer.add_message(
            self._channels[topic],
            log_time=log_time_ns,
            data=data,
            publish_time=log_time_ns if publish_time_ns is None else publish_time_ns,
            sequence=seq,
        )
        self.messages += 1
        if self.tap is not None:
            self.tap(topic, log_time_ns, data, publish_time_ns)

    def flush(self) -> None:
        """Close the open chunk and hand everything to the OS now."""
        self._last_flush = time.monotonic()  # the interval runs from a flush's start
        self._writer.flush()
        self._file.flush()

    def maybe_flush(self) -> None:
        """Flush the open chunk if ``flush_interval_s`` of wall time has passed."""
        if time.monotonic() - self._last_flush >= self.flush_interval_s:
            self.flush()

    def metadata(self, name: str, data: dict[str, Any]) -> None:
        """A metadata record; values are stored as strings (non-strings as JSON)."""
        self._writer.add_metadata(
            name, {k: v if isinstance(v, str) else json.dumps(v) for k, v in data.items()}
        )

    def attachment(self, name: str, media_type: str, data: bytes, log_time_ns: int = 0) -> None:
        self._writer.add_attachment(time.time_ns(), log_time_ns, name, media_type, data)

    def close(self) -> None:
        if self._finished:
            return
        self._finished = True
        try:
            self._writer.finish()
        finally:
            self._file.close()

    def abandon(self) -> None:
        """Close the file as it is, unfinished (after a write failed, e.g. a full disk): its
        complete chunks stay recoverable with ``skinlearn inspect --repair``."""
        self._finished = True
        with contextlib.suppress(OSError):
            self._file.close()

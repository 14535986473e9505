"""The one session-file reader: damage costs the damaged record, not the rest of the file.

Files are recorded with the installed ``skinlearn record`` on the twin and damaged by hand;
what was lost is counted independently with mcap's own readers on the intact original.
"""

from __future__ import annotations

import contextlib
import json
import os
import shutil
import subprocess
import sys
from io import BytesIO
from pathlib import Path

import pandas as pd
import pytest
from mcap.exceptions import EndOfFile
from mcap.reader import make_reader
from mcap.records import Channel, ChunkIndex, Message
from mcap.stream_reader import StreamReader

from skinlearn.record.reader import MAGIC, read_mcap, scan_mcap

SKINLEARN = Path(sys.executable).parent / "skinlearn"
JS = Path(__file__).parent / "js"
Key = tuple[str, int, int]  # topic, sequence, log time: one message


def skinlearn(*args: str | Path, cwd: Path) -> subprocess.CompletedProcess[str]:
    env = {**os.environ, "COLUMNS": "400"}  # no wrapped lines in rich's tables and notes
    return subprocess.run(
        [str(SKINLEARN), *map(str, args)], cwd=cwd, capture_output=True, text=True, env=env
    )


@pytest.fixture(scope="module")
def recording(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A complete 10 s recording (after the warm-up) on the twin, as a user makes one."""
    folder = tmp_path_factory.mktemp("rec")
    res = skinlearn("record", "--duration", "10", "--out", "x.mcap", cwd=folder)
    assert res.returncode == 0, res.stderr
    return folder / "x.mcap"


def chunk_indexes(path: Path) -> list[ChunkIndex]:
    with path.open("rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None and len(summary.chunk_indexes) >= 5
    return list(summary.chunk_indexes)


def messages(path: Path) -> set[Key]:
    """Every message of a finished file, by mcap's seeking reader."""
    with path.open("rb") as f:
        return {(c.topic, m.sequence, m.log_time) for _, c, m in make_reader(f).iter_messages()}


def in_chunk(data: bytes, chunk: ChunkIndex, channels: dict[int, str]) -> set[Key]:
    """The messages of one chunk, by mcap's stream reader on that record alone."""
    start = chunk.chunk_start_offset
    reader = StreamReader(BytesIO(data[start : start + chunk.chunk_length]), skip_magic=True)
    out: set[Key] = set()
    with contextlib.suppress(EndOfFile):  # the record alone has no data-end record after it
        for r in reader.records:
            if isinstance(r, Channel):
                channels[r.id] = r.topic
            elif isinstance(r, Message):
                out.add((channels[r.channel_id], r.sequence, r.log_time))
    return out


def channel_topics(path: Path) -> dict[int, str]:
    with path.open("rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None
    return {cid: c.topic for cid, c in summary.channels.items()}


def damage_chunk(recording: Path, out: Path, which: int) -> tuple[ChunkIndex, set[Key]]:
    """Flip one byte in the middle of the compressed data of chunk ``which`` — or of the next
    one holding more than 100 messages (chunks close on size and on wall time, so one may hold
    only the tail of a tick) — and return it and its messages."""
    data = bytearray(recording.read_bytes())
    topics = channel_topics(recording)
    for chunk in chunk_indexes(recording)[which:]:
        lost = in_chunk(bytes(data), chunk, topics)
        if len(lost) > 100:
            break
    data[chunk.chunk_start_offset + chunk.chunk_length // 2] ^= 0x01
    out.write_bytes(bytes(data))
    return chunk, lost


def inspect_json(path: Path, *flags: str) -> dict[str, object]:
    res = skinlearn("inspect", *flags, "--json", path, cwd=path.parent)
    assert res.returncode == 0, res.stderr
    return dict(json.loads(res.stdout))


def test_a_flipped_byte_in_chunk_3_costs_that_chunk(recording: Path, tmp_path: Path) -> None:
    bad = tmp_path / "bad.mcap"
    chunk, lost = damage_chunk(recording, bad, 2)
    everything = messages(recording)
    r = inspect_json(bad, "--repair")
    assert r["complete"] is True and r["ending"] == ""
    [d] = r["damage"]  # type: ignore[misc]
    start = chunk.chunk_start_offset
    assert (d["record"], d["start"], d["end"]) == ("chunk", start, start + chunk.chunk_length)
    assert d["messages"] == len(lost) > 100
    assert (d["log_start_ns"], d["log_end_ns"]) == (
        min(k[2] for k in lost),
        max(k[2] for k in lost),
    )
    n = len(everything)
    assert r["messages"] == {"kept": n - len(lost), "written": n, "lost": len(lost)}
    # the repaired file holds exactly every other message and opens in mcap's seeking reader
    repaired = tmp_path / "bad.repaired.mcap"
    assert messages(repaired) == everything - lost
    # in words: not truncated; the damaged chunk, its bytes and the messages lost
    res = skinlearn("inspect", bad, cwd=tmp_path)
    assert res.returncode == 0 and "TRUNCATED" not in res.stdout
    assert f"DAMAGED: 1 damaged record(s), {len(lost)} messages lost" in res.stdout
    assert f"chunk at bytes {start}–{start + chunk.chunk_length} skipped" in res.stdout


@pytest.mark.parametrize("flip", [(2, 0x01), (3, 0x40)], ids=["by-256-bytes", "past-the-end"])
def test_a_damaged_chunk_length_is_read_by_the_chunk_index(
    recording: Path, tmp_path: Path, flip: tuple[int, int]
) -> None:
    data = bytearray(recording.read_bytes())
    chunks = chunk_indexes(recording)
    chunk = chunks[len(chunks) // 2]
    at, bit = flip
    data[chunk.chunk_start_offset + at] ^= bit  # a byte of the u64 after the chunk opcode
    bad = tmp_path / "len.mcap"
    bad.write_bytes(bytes(data))
    r = inspect_json(bad, "--repair")
    [d] = r["damage"]  # type: ignore[misc]
    assert d["record"] == "chunk" and d["kept"] is True and d["messages"] == 0
    assert d["start"] == chunk.chunk_start_offset
    everything = messages(recording)
    n = len(everything)
    assert r["complete"] is True
    assert r["messages"] == {"kept": n, "written": n, "lost": 0}
    repaired = tmp_path / "len.repaired.mcap"
    assert messages(repaired) == everything
    npm_reader_agrees(repaired, n)


def npm_reader_agrees(path: Path, n: int) -> None:
    """The independent npm reader (@mcap/core) opens ``path``, indexed and streamed."""
    if shutil.which("node") is None or not (JS / "node_modules" / "@mcap" / "core").exists():
        pytest.skip("node or tests/js/node_modules missing (make test installs them with npm)")
    out = subprocess.run(
        ["node", str(JS / "read_mcap.mjs"), str(path)], capture_output=True, text=True, check=True
    )
    seen = json.loads(out.stdout)
    assert sum(seen["indexed"]["topics"].values()) == n
    assert seen["streamed"] == {"messages": n, "done": True}
    assert "repair" in seen["indexed"]["metadata"]


def test_repaired_damaged_file_opens_in_the_npm_reader(recording: Path, tmp_path: Path) -> None:
    bad = tmp_path / "bad.mcap"
    _, lost = damage_chunk(recording, bad, 2)
    inspect_json(bad, "--repair")
    npm_reader_agrees(tmp_path / "bad.repaired.mcap", len(messages(recording)) - len(lost))


def test_without_an_index_the_reader_resynchronises(recording: Path, tmp_path: Path) -> None:
    """A killed recorder's file (no footer, no index) with a damaged length in the middle."""
    chunks = chunk_indexes(recording)
    data = bytearray(recording.read_bytes()[: chunks[-1].chunk_start_offset + 100])
    topics = channel_topics(recording)
    middle = chunks[len(chunks) // 2]
    lost = in_chunk(bytes(data), middle, topics)
    before_cut = set().union(*(in_chunk(bytes(data), c, topics) for c in chunks[:-1]))
    data[middle.chunk_start_offset + 2] ^= 0x01
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(bytes(data))
    r = inspect_json(cut)
    assert r["complete"] is False and "cut short" in str(r["ending"])
    [d] = r["damage"]  # type: ignore[misc]
    assert d["start"] == middle.chunk_start_offset and d["messages"] == len(lost)
    kept = read_mcap(cut)
    assert kept.message_count == len(before_cut) - len(lost)
    assert not kept.indexed


def test_a_damaged_summary_is_read_without_the_index(recording: Path) -> None:
    data = bytearray(recording.read_bytes())
    summary_start = int.from_bytes(data[-8 - 20 : -8 - 12], "little")
    data[summary_start + 30] ^= 0xFF
    r = scan_mcap(bytes(data), "s.mcap")
    assert not r.indexed and r.complete
    assert [d.record for d in r.damage] == ["summary"]
    assert r.message_count == len(messages(recording))


def test_garbage_between_records_is_skipped(recording: Path) -> None:
    data = recording.read_bytes()
    second = chunk_indexes(recording)[1].chunk_start_offset
    junk = bytes(range(16, 250)) * 3  # no record opcode at its start
    r = scan_mcap(data[:second] + junk + data[second:], "junk.mcap")
    assert r.message_count == len(messages(recording)) and r.complete
    d = r.damage[0]
    assert (d.record, d.start, d.end, d.messages) == ("bytes", second, second + len(junk), None)
    # the footer's summary offset moved with the rest: its CRC fails, the index is not used
    assert [x.record for x in r.damage[1:]] == ["summary"] and not r.indexed


def test_dataset_build_reads_past_the_damage(recording: Path, tmp_path: Path) -> None:
    bad = tmp_path / "bad.mcap"
    chunk, lost = damage_chunk(recording, bad, 2)
    res = skinlearn("dataset", "build", bad, "--out", tmp_path / "ds", cwd=tmp_path)
    assert res.returncode == 0, res.stderr
    start = chunk.chunk_start_offset
    assert f"{bad}: chunk at bytes {start}–{start + chunk.chunk_length} skipped" in res.stderr
    # the build gets the messages inspect --repair keeps: the same table as from the repair
    inspect_json(bad, "--repair")
    res = skinlearn("dataset", "build", tmp_path / "bad.repaired.mcap", "--out", tmp_path / "rp",
                    cwd=tmp_path)  # fmt: skip
    assert res.returncode == 0, res.stderr
    a = pd.read_parquet(tmp_path / "ds" / "ticks.parquet").drop(columns="session")
    b = pd.read_parquet(tmp_path / "rp" / "ticks.parquet").drop(columns="session")
    pd.testing.assert_frame_equal(a, b)
    manifest = json.loads((tmp_path / "ds" / "manifest.json").read_text())
    assert manifest["settings"]["sessions"]["bad"]["complete"] is True
    # the ticks of the damaged chunk are gone, every other tick is there
    ticks = sum(1 for k in messages(recording) if k[0] == "/tick")
    lost_ticks = sum(1 for k in lost if k[0] == "/tick")
    assert lost_ticks > 0
    assert manifest["settings"]["sessions"]["bad"]["ticks_read"] == ticks - lost_ticks


def test_magic_only_file_has_no_channels(tmp_path: Path) -> None:
    p = tmp_path / "m.mcap"
    p.write_bytes(MAGIC)
    res = skinlearn("inspect", p, cwd=tmp_path)
    assert res.returncode == 1 and "no channels could be read" in res.stderr


@pytest.mark.slow
def test_paper_session_with_a_damaged_middle_chunk_length(tmp_path: Path) -> None:
    """The 150 s session of the issue: a flipped byte in the middle chunk's record length."""
    res = skinlearn("record", "--out", "long.mcap", cwd=tmp_path)
    assert res.returncode == 0, res.stderr
    src = tmp_path / "long.mcap"
    data = bytearray(src.read_bytes())
    chunks = chunk_indexes(src)
    data[chunks[len(chunks) // 2].chunk_start_offset + 3] ^= 0x40
    bad = tmp_path / "long-bad.mcap"
    bad.write_bytes(bytes(data))
    n = len(messages(src))
    r = inspect_json(bad, "--repair")
    assert r["messages"] == {"kept": n, "written": n, "lost": 0}
    assert messages(tmp_path / "long-bad.repaired.mcap") == messages(src)

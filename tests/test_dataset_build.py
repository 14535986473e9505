"""``skinlearn dataset build``: alignment against hand-made sessions, bad input, real recordings."""

from __future__ import annotations

import dataclasses
import json
import math
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from mcap.reader import make_reader
from mcap.records import Message
from mcap.writer import CompressionType, Writer

from skinlearn.data.build import (
    BUILD_TOPICS,
    BuildError,
    BuildResult,
    BuildSettings,
    DatasetWarning,
    build_dataset,
    interpolate_valid,
    parse_int_objects,
    read_streams,
)
from skinlearn.data.schema import FEATURES_BI, FEATURES_UNI
from skinlearn.data.table import read_dataset
from skinlearn.frames import MocapFrame, SkinFrame
from skinlearn.record import schema as rec
from skinlearn.record.patterns import PatternConfig, generate
from skinlearn.record.session import SessionConfig, record
from skinlearn.record.writer import SessionWriter
from skinlearn.rig.sim import SimRig
from skinlearn.sim.config import TwinConfig

MS = 1_000_000


def write_session(
    path: Path,
    *,
    ticks: Sequence[tuple[int, int]],
    pwm: Sequence[tuple[float, float]],
    skin: Sequence[tuple[int, Sequence[int]]],
    curvature: Sequence[tuple[int, float, bool, float]],
    events: Sequence[tuple[int, str]] = (),
    rate_hz: float = 100.0,
    warmup_end_s: float = 0.0,
    skin_channels: Sequence[str] = ("A", "B"),
    compartments: Sequence[str] = ("A", "B"),
    skin_seq: Sequence[int] | None = None,
) -> Path:
    """A session file made by hand: ``ticks`` (scheduled ns, log ns), one ``pwm`` command per
    tick (sent by that tick), ``skin`` frames (log ns, ADC), ``curvature`` frames (log ns, rad,
    valid, latency s) and ``events`` (log ns, kind). Tick k is scheduled at ticks[k][0]; its
    ``skin_seq`` is that of the newest frame received by its log time unless given."""
    w = SessionWriter(
        path,
        channel_metadata={
            rec.SKIN.name: {"channels": ",".join(skin_channels)},
            rec.PWM.name: {"compartments": ",".join(compartments)},
        },
    )
    w.metadata(
        "session",
        {
            "rate_hz": rate_hz,
            "warmup_end_s": warmup_end_s,
            "rig": {"skin_channels": list(skin_channels), "compartments": list(compartments)},
        },
    )
    out: list[tuple[int, int, str, bytes, int]] = []  # (log, order, topic, data, publish)
    for k, ((sched, log), duty) in enumerate(zip(ticks, pwm, strict=True)):
        # as a recorder logs it: the newest skin frame (frame i has seq i) received by then
        seq = sum(1 for t, _ in skin if t <= log) - 1 if skin_seq is None else skin_seq[k]
        out.append((log, 1, rec.PWM.name, rec.encode_pwm(k, duty), sched))
        out.append((log, 2, rec.TICK.name, rec.encode_tick(k, sched, log - sched, seq, -1), sched))
    for i, (log, adc) in enumerate(skin):
        frame = SkinFrame(seq=i, device_time_us=log // 1000, adc=tuple(adc), host_time_ns=log)
        out.append((log, 0, rec.SKIN.name, rec.encode_skin(frame), log))
    for i, (log, q, valid, latency) in enumerate(curvature):
        out.append((log, 0, rec.CURVATURE.name, rec.encode_curvature(i, q, valid, latency), log))
    for log, kind in events:
        out.append((log, 3, rec.EVENTS.name, rec.encode_event(kind), log))
    for log, _, topic, data, publish in sorted(out, key=lambda m: (m[0], m[1])):
        w.write(topic, log, data, publish)
    w.close()
    return path


def ticks_at(
    n: int, period_ms: int = 10, late: dict[int, int] | None = None
) -> list[tuple[int, int]]:
    late = late or {}
    return [(k * period_ms * MS, k * period_ms * MS + late.get(k, 0)) for k in range(n)]


# The hand-made session of most tests: 20 ticks at 100 Hz, tick 3 ran 2 ms late; tick k sends
# duty (0.1·(k+1), 0.01·(k+1)); skin channel order B,A; curvature with latency and a gap.
N_TICKS = 20
SKIN = [
    (0, (200, 100)),
    (10 * MS, (210, 110)),
    (15 * MS, (215, 115)),
    (31 * MS, (231, 131)),
    (33 * MS, (233, 133)),
    *[(t * MS, (200 + t, 100 + t)) for t in range(50, 200, 10)],
]
CURVATURE = [
    (5 * MS, 0.10, True, 0.005),  # pose at 0 ms
    (25 * MS, 0.30, True, 0.005),  # pose at 20 ms
    (30 * MS, 9.99, False, 0.005),  # tracking lost: ignored
    (45 * MS, 0.50, True, 0.005),  # pose at 40 ms
    (60 * MS, 0.80, True, 0.0),  # pose at 60 ms
    (185 * MS, 1.00, True, 0.005),  # pose at 180 ms: 120 ms after the last valid frame
]


def basic(path: Path, **kw: object) -> Path:
    args: dict[str, object] = dict(
        ticks=ticks_at(N_TICKS, late={3: 2 * MS}),
        pwm=[(0.1 * (k + 1), 0.01 * (k + 1)) for k in range(N_TICKS)],
        skin=SKIN,
        curvature=CURVATURE,
        skin_channels=("B", "A"),
    )
    args.update(kw)
    return write_session(path, **args)  # type: ignore[arg-type]


def build(paths: Sequence[Path], out: Path, **kw: object) -> BuildResult:
    """Build with the warnings collected in ``result.warnings`` only."""
    return build_dataset(paths, out, BuildSettings(**kw), on_warning=lambda _: None)  # type: ignore[arg-type]


def test_alignment_of_a_known_session(tmp_path: Path) -> None:
    r = build([basic(tmp_path / "s.mcap")], tmp_path / "ds")
    assert r.warnings == [f"{tmp_path / 's.mcap'}: 12 of 20 ticks (60 %) have no ground truth"]
    t = r.table
    assert len(t) == N_TICKS
    # row time: the scheduled time since the first tick, even for the late tick 3
    np.testing.assert_allclose(t["t_s"], np.arange(N_TICKS) * 0.01, rtol=0, atol=1e-12)
    # PWM in force = the previous tick's command, 0 for the first tick
    expect_a = [0.0] + [0.1 * k for k in range(1, N_TICKS)]
    np.testing.assert_array_equal(t["pwm_a"], np.array(expect_a, np.float32))
    np.testing.assert_array_equal(
        t["pwm_b"], np.array([0.01 * k for k in range(N_TICKS)], np.float32)
    )
    # skin: newest frame at or before the tick ran (tick 3 at 32 ms sees 31 ms, not 33 ms),
    # channels mapped by name (the file's order is B, A)
    assert t["skin_a"].tolist()[:8] == [100, 110, 115, 131, 133, 150, 160, 170]
    assert t["skin_b"].tolist()[:8] == [200, 210, 215, 231, 233, 250, 260, 270]
    # curvature: interpolated at pose time (log − latency) between valid frames
    q = t["curvature_rad"].to_numpy()
    assert q[:7] == pytest.approx([0.10, 0.20, 0.30, 0.42, 0.50, 0.65, 0.80], abs=1e-12)
    valid = t["valid"].to_numpy()
    # ticks 7–17 fall in the 120 ms gap; 18 is exactly on a frame; 19 is after the last frame
    assert valid.tolist() == [True] * 7 + [False] * 11 + [True, False]
    assert np.isnan(q[~valid]).all()
    assert q[18] == pytest.approx(1.0, abs=1e-12)
    assert r.manifest.invalid == 12
    assert r.sessions[0].invalid_mocap == 12 and r.sessions[0].invalid_skin == 0
    assert r.manifest.features == FEATURES_BI  # compartment B was commanded
    assert r.manifest.rate_hz == 100.0


def test_skin_is_the_frame_the_tick_logged(tmp_path: Path) -> None:
    """The contract: a tick's skin is the frame it read (/tick's skin_seq), even where that
    frame's receive time is after the tick's log time (it arrived between the tick's clock
    reading and its serial read) — not the newest frame by time."""
    ticks = ticks_at(N_TICKS, late={3: 2 * MS})
    logged = [sum(1 for t, _ in SKIN if t <= log) - 1 for _, log in ticks]
    logged[2] = 3  # tick 2 (20 ms) read frame 3 (received at 31 ms, read early)
    r = build([basic(tmp_path / "s.mcap", skin_seq=logged)], tmp_path / "ds", drop_warmup=False)
    t = r.table
    assert (t["skin_a"].iloc[2], t["skin_b"].iloc[2]) == (131, 231)  # channels are B,A
    assert t["skin_a"].tolist()[:4] == [100, 110, 131, 131]
    assert t["valid"].iloc[2]  # a frame from the tick's future is not stale


def test_gap_threshold_is_configurable(tmp_path: Path) -> None:
    r = build([basic(tmp_path / "s.mcap")], tmp_path / "ds", max_gap_s=0.15)
    t = r.table
    assert t["valid"].tolist() == [True] * 19 + [False]
    # tick 12 at 120 ms: halfway between 0.8 (60 ms) and 1.0 (180 ms)
    assert t["curvature_rad"].iloc[12] == pytest.approx(0.9, abs=1e-12)
    assert r.manifest.settings["max_gap_s"] == 0.15


def test_interpolate_valid_edges() -> None:
    frames = np.array([0, 10, 30], dtype=np.int64)
    values = np.array([0.0, 1.0, 3.0])
    q, ok = interpolate_valid(np.array([-1, 0, 5, 10, 29, 30, 31], np.int64), frames, values, 20)
    assert ok.tolist() == [False, True, True, True, True, True, False]
    assert q[1:6] == pytest.approx([0.0, 0.5, 1.0, 2.9, 3.0])
    q, ok = interpolate_valid(np.array([15], np.int64), frames, values, 19)
    assert not ok[0] and math.isnan(q[0])  # the 20 ns bracket is longer than 19 ns
    q, ok = interpolate_valid(np.array([1, 2], np.int64), np.array([], np.int64), np.array([]), 5)
    assert not ok.any()


def test_warmup_dropped_by_event_or_metadata(tmp_path: Path) -> None:
    by_event = basic(tmp_path / "event.mcap", events=[(20 * MS, "warmup_end")])
    by_meta = basic(tmp_path / "meta.mcap", warmup_end_s=0.02)
    for path in (by_event, by_meta):
        r = build([path], tmp_path / f"ds-{path.stem}")
        t = r.table
        assert len(t) == N_TICKS - 2
        assert t["t_s"].iloc[0] == pytest.approx(0.02)  # time stays on the session's clock
        assert t["pwm_a"].iloc[0] == np.float32(0.2)  # the command of tick 1, in the warm-up
        assert r.sessions[0].warmup_dropped == 2
    r = build([by_event], tmp_path / "keep", drop_warmup=False)
    assert len(r.table) == N_TICKS


def test_stale_skin_is_invalid(tmp_path: Path) -> None:
    dense = [(k * 10 * MS, 0.01 * k, True, 0.0) for k in range(N_TICKS + 1)]
    path = basic(tmp_path / "s.mcap", skin=SKIN[:6], curvature=dense)  # last skin at 50 ms
    r = build([path], tmp_path / "ds")
    # ticks at 160–190 ms see a skin frame more than 100 ms old
    assert r.table["valid"].tolist() == [True] * 16 + [False] * 4
    assert r.sessions[0].invalid_skin == 4 and r.sessions[0].invalid_mocap == 0
    assert r.table["skin_a"].iloc[-1] == 150  # the stale value is kept for the sequence


def test_leading_ticks_without_skin_are_dropped(tmp_path: Path) -> None:
    path = basic(tmp_path / "s.mcap", skin=SKIN[3:])  # first skin frame at 31 ms
    r = build([path], tmp_path / "ds")
    assert len(r.table) == N_TICKS - 3  # ticks at 0, 10, 20 ms had no skin reading
    assert r.sessions[0].no_skin_dropped == 3
    assert r.table["skin_a"].iloc[0] == 131


def test_rig_with_only_skin_a(tmp_path: Path) -> None:
    skin = [(t, (a,)) for t, (_, a) in SKIN]
    pwm = [(0.1 * (k + 1), 0.0) for k in range(N_TICKS)]
    path = basic(tmp_path / "s.mcap", skin=skin, skin_channels=("A",), pwm=pwm)
    r = build([path], tmp_path / "ds")
    assert "skin_b" not in r.table and r.manifest.sensors == ("skin_a",)
    assert r.table["skin_a"].iloc[3] == 131
    assert r.manifest.features == FEATURES_UNI
    with pytest.raises(BuildError, match="need skin_b, which the recording lacks"):
        build([path], tmp_path / "bi", features="bi")


def test_sessions_with_different_rates_or_channels_are_refused(tmp_path: Path) -> None:
    a = basic(tmp_path / "a.mcap")
    b = basic(tmp_path / "b.mcap", rate_hz=85.0)
    with pytest.raises(BuildError, match=r"different rates: a\.mcap at 100 Hz, b\.mcap at 85 Hz"):
        build([a, b], tmp_path / "ds")
    c = basic(tmp_path / "c.mcap", skin=[(t, (a,)) for t, (_, a) in SKIN], skin_channels=("A",))
    with pytest.raises(
        BuildError, match=r"different skin channels: a\.mcap has B,A, c\.mcap has A"
    ):
        build([a, c], tmp_path / "ds")


def test_duplicates_unknown_test_and_existing_output(tmp_path: Path) -> None:
    a = basic(tmp_path / "a.mcap")
    copy = tmp_path / "copy.mcap"
    copy.write_bytes(a.read_bytes())
    with pytest.raises(BuildError, match="the same recording twice"):
        build([a, copy], tmp_path / "ds")
    sub = tmp_path / "sub"
    sub.mkdir()
    basic(sub / "a.mcap", rate_hz=100.0, pwm=[(0.0, 0.0)] * N_TICKS)
    with pytest.raises(BuildError, match="two sessions named 'a'"):
        build([a, sub / "a.mcap"], tmp_path / "ds")
    with pytest.raises(BuildError, match=r"--test nope: no such session \(sessions: a\)"):
        build([a], tmp_path / "ds", test=("nope",))
    build([a], tmp_path / "ds")
    with pytest.raises(BuildError, match="already there"):
        build([a], tmp_path / "ds")
    build([a], tmp_path / "ds", overwrite=True)


def test_bad_json_and_missing_fields_are_named(tmp_path: Path) -> None:
    path = tmp_path / "bad.mcap"
    w = SessionWriter(path, channel_metadata={rec.SKIN.name: {"channels": "A,B"}})
    w.metadata("session", {"rate_hz": 100.0})
    w.write(rec.TICK.name, 0, rec.encode_tick(0, 0, 0, -1, -1))
    w.write(rec.SKIN.name, 0, b'{"seq":0,"device_time_us":0,"adc":[1,2]}')
    w.write(rec.SKIN.name, 1, b'{"seq":1,"device_time_us":1,"adc":[1,')
    w.write(rec.CURVATURE.name, 0, rec.encode_curvature(0, 0.0, True, 0.0))
    w.close()
    with pytest.raises(BuildError, match="/skin message #1 is not valid JSON"):
        read_streams(path)
    path = tmp_path / "fields.mcap"
    w = SessionWriter(path, channel_metadata={rec.SKIN.name: {"channels": "A,B"}})
    w.write(rec.TICK.name, 0, b'{"tick":0}')
    w.write(rec.SKIN.name, 0, b'{"seq":0,"device_time_us":0,"adc":[1,2]}')
    w.write(rec.CURVATURE.name, 0, rec.encode_curvature(0, 0.0, True, 0.0))
    w.close()
    with pytest.raises(BuildError, match="/tick messages lack the field 'scheduled_ns'"):
        read_streams(path)


def test_bulk_integer_parser_equals_json_or_declines() -> None:
    skin = [rec.encode_skin(SkinFrame(i, 1000 * i, (500 + i, -3 * i), 0)) for i in range(50)]
    parsed = parse_int_objects(skin)
    assert parsed is not None
    table, layout = parsed
    decoded = [json.loads(m) for m in skin]
    assert table[:, layout["adc"][0]].tolist() == [d["adc"] for d in decoded]
    assert table[:, layout["seq"][0].start].tolist() == [d["seq"] for d in decoded]
    assert layout["adc"][1] and not layout["seq"][1]
    declines = [
        [*skin[:10], b'{"device_time_us":1,"seq":2,"adc":[3,4]}'],  # another key order
        [*skin[:10], b'{"seq":1,"device_time_us":1,"adc":[3,4,5]}'],  # another list length
        [*skin[:10], b'{"seq":1,"device_time_us":1,"adc":[3,4.5]}'],  # a float
        [*skin[:10], b'{"seq":1,"device_time_us":1-2,"adc":[3,4]}'],  # not JSON
        [*skin[:10], b'{"seq":1,"device_time_us":--2,"adc":[3,4]}'],  # not JSON
        [b'{"k2":1}', b'{"k2":2}'],  # a digit in a key
        [rec.encode_pwm(0, (0.5, 0.0))],  # floats
        [rec.encode_event("start")],  # strings
    ]
    for items in declines:
        assert parse_int_objects(items) is None, items[-1]


def test_empty_and_non_mcap_files(tmp_path: Path) -> None:
    empty = tmp_path / "empty.mcap"
    empty.touch()
    with pytest.raises(BuildError, match=r"empty\.mcap: empty file"):
        build([empty], tmp_path / "ds")
    text = tmp_path / "notes.mcap"
    text.write_text("time,pwm\n0,0.5\n")
    with pytest.raises(BuildError, match=r"notes\.mcap: not an MCAP file"):
        build([text], tmp_path / "ds")
    magic_only = tmp_path / "magic.mcap"
    magic_only.write_bytes(b"\x89MCAP0\r\n")
    with pytest.raises(BuildError, match="no skinlearn channels could be read"):
        build([magic_only], tmp_path / "ds")
    with pytest.raises(BuildError, match="no such file"):
        build([tmp_path / "missing.mcap"], tmp_path / "ds")
    assert not (tmp_path / "ds").exists()


def test_session_without_valid_mocap_is_refused(tmp_path: Path) -> None:
    lost = [(t, q, False, lat) for t, q, _, lat in CURVATURE]
    path = basic(tmp_path / "lost.mcap", curvature=lost)
    with pytest.raises(BuildError, match=r"lost\.mcap: no valid motion-capture frame"):
        build([path], tmp_path / "ds")


def rewrite(src: Path, dst: Path, **writer: object) -> Path:
    """Copy a session file with other mcap writer options (chunking, compression)."""
    with src.open("rb") as f, dst.open("wb") as out:
        reader = make_reader(f)
        w = Writer(out, **writer)  # type: ignore[arg-type]
        w.start(profile="skinlearn", library="test")
        summary = reader.get_summary()
        assert summary is not None
        schema_ids = {
            sid: w.register_schema(s.name, s.encoding, s.data) for sid, s in summary.schemas.items()
        }
        channel_ids = {
            cid: w.register_channel(
                c.topic, c.message_encoding, schema_ids[c.schema_id], c.metadata
            )
            for cid, c in summary.channels.items()
        }
        for md in reader.iter_metadata():
            w.add_metadata(md.name, md.metadata)
        for _, channel, m in reader.iter_messages(log_time_order=False):
            w.add_message(channel_ids[channel.id], m.log_time, m.data, m.publish_time, m.sequence)
        w.finish()
    return dst


@pytest.mark.parametrize(
    "options",
    [
        {"use_chunking": False},
        {"compression": CompressionType.LZ4},
        {"compression": CompressionType.NONE},
    ],
    ids=["unchunked", "lz4", "uncompressed"],
)
def test_other_mcap_layouts_give_the_same_table(tmp_path: Path, options: dict[str, object]) -> None:
    src = basic(tmp_path / "s.mcap")
    ref = build([src], tmp_path / "ref").table
    other = rewrite(src, tmp_path / "other.mcap", **options)
    r = build([other], tmp_path / "other")
    pd.testing.assert_frame_equal(r.table.drop(columns="session"), ref.drop(columns="session"))
    assert r.sessions[0].complete


def test_session_without_metadata_estimates_the_rate(tmp_path: Path) -> None:
    src = basic(tmp_path / "s.mcap")
    bare = tmp_path / "bare.mcap"
    with src.open("rb") as f, bare.open("wb") as out:  # the same file without its metadata
        reader = make_reader(f)
        w = Writer(out)
        w.start()
        summary = reader.get_summary()
        assert summary is not None
        ids = {}
        for cid, c in summary.channels.items():
            s_ = summary.schemas[c.schema_id]
            ids[cid] = w.register_channel(
                c.topic, c.message_encoding, w.register_schema(s_.name, s_.encoding, s_.data),
                c.metadata,
            )  # fmt: skip
        for _, channel, m in reader.iter_messages():
            w.add_message(ids[channel.id], m.log_time, m.data, m.publish_time, m.sequence)
        w.finish()
    r = build([bare], tmp_path / "ds")
    assert r.manifest.rate_hz == pytest.approx(100.0)
    assert any("no rate_hz in the session metadata: 100 Hz" in w for w in r.warnings)


# --- real recordings of the twin -------------------------------------------------------------


class NoMocapRig(SimRig):
    """The twin with its motion capture switched off."""

    def __init__(self, cfg: TwinConfig) -> None:
        super().__init__(cfg)
        self.info = dataclasses.replace(self.info, mocap_rate_hz=0.0)

    def _read_mocap(self) -> list[MocapFrame]:
        super()._read_mocap()
        return []


def _record(path: Path, seed: int, seconds: float, flush_interval_s: float = 0.5) -> Path:
    schedule = generate(
        PatternConfig(kind="uni", duration_s=seconds, seed=seed, warmup_interval_s=0.25)
    )
    record(
        SimRig(TwinConfig(seed=seed)),
        schedule,
        path,
        SessionConfig(rate_hz=85.0, flush_interval_s=flush_interval_s),
    )
    return path


@pytest.fixture(scope="module")
def recordings(tmp_path_factory: pytest.TempPathFactory) -> list[Path]:
    """Three 5 s uni sessions (after a 2 s warm-up) at 85 Hz, one chunk per tick."""
    folder = tmp_path_factory.mktemp("rec")
    return [_record(folder / f"s{i}.mcap", i, 5.0, flush_interval_s=0.0) for i in range(3)]


def test_real_recordings_build(recordings: list[Path], tmp_path: Path) -> None:
    r = build(recordings, tmp_path / "ds", test=("s2",))
    t, manifest = read_dataset(tmp_path / "ds")
    per_session = round(5.0 * 85)  # the warm-up (2 s = 170 ticks) dropped
    assert [s.rows for s in r.sessions] == [per_session] * 3
    assert [s.warmup_dropped for s in r.sessions] == [170] * 3
    n = 2 * per_session
    # 0.15 × 850 = 127.5 → 128 (half up); per session 63.75 → 64 each by largest remainder
    assert manifest.counts == {"train": n - 256, "alpha": 128, "beta": 128, "test": per_session}
    assert r.sessions[0].splits == {"train": 297, "alpha": 64, "beta": 64}
    assert (t.loc[t["session"] == "s2", "split"] == "test").all()
    assert manifest.features == FEATURES_UNI
    assert [s.session for s in manifest.sources] == ["s0", "s1", "s2"]
    assert manifest.sources[0].sha256 == r.sessions[0].sha256
    assert manifest.settings["sessions"]["s0"]["complete"] is True
    # the first row's PWM is the warm-up's last command (vented); the pattern starts at 2 s
    assert t["t_s"].iloc[0] == pytest.approx(2.0)
    assert t["pwm_a"].iloc[0] == 0.0
    # every message on the build's topics was decoded
    assert r.sessions[0].decoded == sum(1 for _ in _messages(recordings[0], BUILD_TOPICS))
    # the aligned mocap curvature matches the twin's true curvature at each tick (/twin/truth,
    # one per tick; row i of s0 is tick 170 + i) to within the mocap noise
    truth = np.array(
        [json.loads(m.data)["curvature_rad"] for m in _messages(recordings[0], ["/twin/truth"])]
    )[170:]
    s0 = t.loc[t["session"] == "s0"]
    valid = s0["valid"].to_numpy()
    assert valid.sum() > 0.9 * per_session
    err_deg = np.degrees(s0["curvature_rad"].to_numpy()[valid] - truth[valid])
    assert np.sqrt(np.mean(err_deg**2)) < 0.3
    assert np.ptp(np.degrees(truth)) > 20  # and the robot did move


def _messages(path: Path, topics: Sequence[str]) -> list[Message]:
    with path.open("rb") as f:
        return [m for _, _, m in make_reader(f).iter_messages(topics=list(topics))]


def _chunks(path: Path) -> list[tuple[int, int]]:
    with path.open("rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None
    return [(c.chunk_start_offset, c.chunk_length) for c in summary.chunk_indexes]


@pytest.mark.parametrize("where", ["boundary", "mid-chunk"])
def test_truncated_file_builds_from_complete_chunks(
    recordings: list[Path], tmp_path: Path, where: str
) -> None:
    src = recordings[0]
    full = build([src], tmp_path / "full", drop_warmup=False).table
    chunks = _chunks(src)
    start, length = chunks[len(chunks) // 2]
    cut = start if where == "boundary" else start + length // 2
    cut_file = tmp_path / "cut.mcap"
    cut_file.write_bytes(src.read_bytes()[:cut])
    with pytest.warns(DatasetWarning, match=r"cut\.mcap: not finished") as record_:
        r = build_dataset([cut_file], tmp_path / "cut", BuildSettings(drop_warmup=False))
    message = str(record_[0].message)
    assert ("cut short" in message) == (where == "mid-chunk")
    s = r.sessions[0]
    assert not s.complete and s.problem
    # about half the ticks survive, exactly those of the complete chunks (one tick per chunk)
    assert 0.3 * len(full) < len(r.table) < 0.7 * len(full)
    head = full.iloc[: len(r.table)]
    for col in ("t_s", "pwm_a", "pwm_b", "skin_a", "skin_b"):
        np.testing.assert_array_equal(r.table[col].to_numpy(), head[col].to_numpy())
    both = r.table["valid"].to_numpy() & head["valid"].to_numpy()
    np.testing.assert_allclose(
        r.table["curvature_rad"].to_numpy()[both], head["curvature_rad"].to_numpy()[both]
    )
    assert both.sum() >= len(r.table) - 3  # only the last ticks lose their upper bracket
    assert r.manifest.settings["sessions"]["cut"]["complete"] is False


def test_damaged_chunk_costs_only_that_chunk(recordings: list[Path], tmp_path: Path) -> None:
    src = recordings[0]
    full = build([src], tmp_path / "full", drop_warmup=False)
    chunks = _chunks(src)
    m = len(chunks) // 2
    start, length = chunks[m]
    data = bytearray(src.read_bytes())
    data[start + length - 20 : start + length - 10] = bytes(10)  # inside the compressed data
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(bytes(data))
    r = build([bad], tmp_path / "bad", drop_warmup=False)
    # one warning names the file and the skipped bytes; the file is still complete
    assert any(
        f"bad.mcap: chunk at bytes {start}–{start + length} skipped" in w for w in r.warnings
    )
    assert r.sessions[0].complete and "skipped" in r.sessions[0].problem
    # one tick per chunk (after the set-up's chunks): exactly one tick is lost, and the next
    # one, whose duty in force (the lost tick's command) is unknown, is invalid
    assert r.sessions[0].ticks_read == full.sessions[0].ticks_read - 1
    assert r.sessions[0].invalid_lost == 1
    t, f = r.table, full.table
    missing = sorted(set(f["t_s"]) - set(t["t_s"]))
    assert len(missing) == 1
    lost_tick = int(np.flatnonzero(f["t_s"].to_numpy() == missing[0])[0])
    assert 0 < lost_tick < len(f) - 1
    kept = f.drop(index=lost_tick).reset_index(drop=True)
    for col in ("t_s", "pwm_a", "pwm_b", "skin_a", "skin_b"):
        np.testing.assert_array_equal(t[col].to_numpy(), kept[col].to_numpy())
    assert not t["valid"].iloc[lost_tick]  # the tick after the lost one
    same = np.ones(len(t), dtype=bool)
    same[lost_tick] = False
    np.testing.assert_array_equal(t["valid"].to_numpy()[same], kept["valid"].to_numpy()[same])


def test_truncated_before_any_tick_is_an_error(recordings: list[Path], tmp_path: Path) -> None:
    cut_file = tmp_path / "early.mcap"
    cut_file.write_bytes(recordings[0].read_bytes()[: _chunks(recordings[0])[0][0] + 20])
    with pytest.raises(BuildError, match=r"early\.mcap: no skinlearn channels could be read"):
        build([cut_file], tmp_path / "ds")


def test_session_without_mocap_is_refused(tmp_path: Path) -> None:
    path = tmp_path / "nomocap.mcap"
    schedule = generate(PatternConfig(kind="uni", duration_s=2.0, warmup=False))
    record(NoMocapRig(TwinConfig()), schedule, path, SessionConfig(rate_hz=85.0))
    with pytest.raises(BuildError, match=r"nomocap.mcap: no motion capture \(/curvature\)"):
        build([path], tmp_path / "ds")

"""The live view (``--live``): the shape's geometry, the bounded queue, the layout, and the
installed command served to an independent client (npm ``@foxglove/ws-protocol``) in real time.
"""

from __future__ import annotations

import json
import math
import os
import re
import shutil
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import pytest
from test_control_fixtures import make_bundle

from skinlearn.cli.common import live_argv
from skinlearn.cli.layout import LAYOUT_PATH, layout_json, layout_topics
from skinlearn.config import ConfigError
from skinlearn.control.schema import CONTROL
from skinlearn.kinematics import pcc_tip_position, rotate
from skinlearn.record import schema
from skinlearn.record.inspect import read_session
from skinlearn.record.live import (
    DEFAULT_ADDRESS,
    SCENE_TOPIC,
    LiveServer,
    ShapeView,
    parse_address,
    pcc_backbone,
    tangent_and_length,
)
from skinlearn.rig.sim import SimRig

ROOT = Path(__file__).resolve().parents[1]
JS = ROOT / "tests" / "js"
SKINLEARN = Path(sys.executable).parent / "skinlearn"
pytest.importorskip("foxglove", reason="the live view needs foxglove-sdk (pip install .[live])")


# -- geometry ----------------------------------------------------------------------------------
X, Y, Z = (1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0)


def close(a: tuple[float, ...], b: tuple[float, ...], tol: float = 1e-9) -> bool:
    return all(abs(p - q) <= tol for p, q in zip(a, b, strict=True))


@pytest.mark.parametrize("q", [-1.2, -0.3, 1e-8, 0.0, 0.5, 2.0])
def test_one_segment_ends_where_the_pcc_tip_is(q: float) -> None:
    pts = pcc_backbone((0.0, 0.0, 0.0), X, Y, [q], [0.124])
    assert close(pts[-1], pcc_tip_position(q, 0.124), 1e-12)
    assert close(pts[0], (0.0, 0.0, 0.0))
    # every point lies on the circle of radius L/q through the base (centre at (0, L/q))
    if abs(q) > 1e-3:
        r = 0.124 / q
        assert all(abs(math.hypot(p[0], p[1] - r) - abs(r)) < 1e-12 for p in pts)


def test_segments_chain_into_the_same_arc_and_a_full_circle_closes() -> None:
    one = pcc_backbone((0.1, 0.2, 0.3), X, Y, [0.9], [0.2], points_per_segment=8)
    two = pcc_backbone((0.1, 0.2, 0.3), X, Y, [0.45, 0.45], [0.1, 0.1], points_per_segment=4)
    assert all(close(a, b, 1e-12) for a, b in zip(one, two, strict=True))
    circle = pcc_backbone((0.0, 0.0, 0.0), X, Y, [math.pi, math.pi], [0.05, 0.05])
    assert close(circle[-1], (0.0, 0.0, 0.0), 1e-12)
    # the top of the circle: diameter 2 r = 2 · 0.1 / 2π
    assert max(p[1] for p in circle) == pytest.approx(0.1 / math.pi, abs=1e-4)
    s = pcc_backbone((0.0, 0.0, 0.0), X, Y, [0.0], [0.3])  # straight: along the tangent
    assert close(s[-1], (0.3, 0.0, 0.0))
    # opposite bends in two segments: an S whose tip heads along the base tangent again
    zig = pcc_backbone((0.0, 0.0, 0.0), X, Y, [0.6, -0.6], [0.1, 0.1], points_per_segment=64)
    d = (zig[-1][0] - zig[-2][0], zig[-1][1] - zig[-2][1])
    assert abs(d[1] / d[0]) < 0.01


def test_tangent_and_length_from_the_twins_true_poses() -> None:
    rig = SimRig()
    m, length = rig.twin.mocap, rig.twin.cfg.segment.length_m  # the twin's L
    for q in (-0.8, 0.05, 0.7):
        (bp, bq), (tp, _) = m.true_poses([q])
        normal_w = rotate(bq, m.normal_in_base)
        t, ell = tangent_and_length(bp, tp, normal_w, q)
        assert ell == pytest.approx(length, rel=1e-9)
        assert close(t, rotate(m.mount, X), 1e-9)  # the segment's x axis in the world


def _twin_messages(seconds: float = 1.0) -> list[tuple[str, int, bytes]]:
    """A short twin session's messages as the file got them (the writer's tap)."""
    from skinlearn.record.patterns import PatternConfig, generate
    from skinlearn.record.session import SessionConfig, record

    got: list[tuple[str, int, bytes]] = []

    class Tap:
        def __init__(self) -> None:
            self.put = lambda topic, t, data, pub=None: got.append((topic, t, data))

        def advertise(self, *a: Any) -> None:
            pass

    import tempfile

    with tempfile.TemporaryDirectory() as tmp:
        sched = generate(PatternConfig(kind="uni", duration_s=seconds, warmup=False))
        record(SimRig(), sched, Path(tmp) / "s.mcap", SessionConfig(), live=Tap())  # type: ignore[arg-type]
    return got


def test_the_mocap_arc_ends_at_the_measured_tip() -> None:
    rig = SimRig()
    view = ShapeView(rig.info)
    assert view.arcs() == {}  # nothing yet
    messages = _twin_messages(3.0)
    for topic, _, data in messages[: len(messages) * 2 // 3]:  # mid-session: the robot is bent
        view.feed(topic, data)
    assert abs(view.angles()["mocap"]) > 0.1
    arcs = view.arcs()
    assert set(arcs) == {"mocap", "truth"}  # no controller in a recording
    tip = json.loads(view._latest["/mocap/tip"])["pose"]["position"]
    end = arcs["mocap"][-1]
    assert math.dist(end, (tip["x"], tip["y"], tip["z"])) < 1e-3  # mocap noise: 0.1 mm
    assert math.dist(end, arcs["truth"][-1]) < 0.01  # truth and mocap agree to ~1 cm


# -- the queue and the address ------------------------------------------------------------------
def test_a_full_queue_drops_the_oldest_and_counts_them() -> None:
    with LiveServer(port=0, queue_size=100) as live:
        drain = live._drain
        live._drain = lambda: None  # type: ignore[method-assign]  # a live thread that is stuck
        t0 = time.perf_counter()
        for i in range(1000):
            live.put("/tick", i, b"{}")
        per_put_us = (time.perf_counter() - t0) / 1000 * 1e6
        st = live.stats
        assert (st.queued, st.dropped, st.sent) == (1000, 900, 0)
        assert [t for _, t, _ in live._queue] == list(range(900, 1000))  # the newest kept
        assert per_put_us < 50  # an append, not a send
        live._drain = drain  # type: ignore[method-assign]
    assert live.stats.dropped == 900 and not live._queue  # close() took what was kept


def test_the_address() -> None:
    assert parse_address(DEFAULT_ADDRESS) == ("127.0.0.1", 8765)
    assert parse_address("[::1]:0") == ("::1", 0)
    assert parse_address("lab-pc.local:9000") == ("lab-pc.local", 9000)
    for bad in ("8765", "127.0.0.1:", "host:99999", "a b:1", "bundle/"):
        with pytest.raises(ConfigError, match="--live"):
            parse_address(bad)
    assert live_argv(["record", "--live"]) == ["record", f"--live={DEFAULT_ADDRESS}"]
    assert live_argv(["run", "--live", "b/"]) == ["run", f"--live={DEFAULT_ADDRESS}", "b/"]
    assert live_argv(["record", "--live", "0.0.0.0:9"]) == ["record", "--live", "0.0.0.0:9"]
    assert live_argv(["record", "--live", "--seed", "1"])[1] == f"--live={DEFAULT_ADDRESS}"


def test_a_busy_port_is_one_line_naming_it(tmp_path: Path) -> None:
    with LiveServer(port=0) as live:
        r = subprocess.run(
            [str(SKINLEARN), "record", "--duration", "1", "--no-warmup",
             "--out", str(tmp_path / "x.mcap"), "--live", f"127.0.0.1:{live.port}"],
            capture_output=True, text=True, timeout=120,
        )  # fmt: skip
    assert r.returncode == 1, r.stdout + r.stderr
    [line] = r.stderr.strip().splitlines()
    assert f"127.0.0.1:{live.port}" in line and "live view" in line
    assert not (tmp_path / "x.mcap").exists()


# -- the layout -----------------------------------------------------------------------------------
def test_the_layout_file_is_up_to_date() -> None:
    assert (ROOT / LAYOUT_PATH).read_text() == layout_json(), "run: make docs"
    topics = layout_topics(layout_json())
    assert {SCENE_TOPIC, schema.SKIN.name, schema.PWM.name, CONTROL.name} <= topics


# -- the installed command, served to an independent client --------------------------------------
def _need_node() -> None:
    if shutil.which("node") is None or not (JS / "node_modules" / "@foxglove").exists():
        pytest.skip("node or tests/js/node_modules missing (make test installs them with npm)")


def _served(args: list[str], cwd: Path, seconds: float, mode: str = "read") -> dict[str, Any]:
    """Run ``skinlearn ARGS --live 127.0.0.1:0``; once it prints its URL, a client reads for
    ``seconds``. Returns the client's report with the command's exit code and output."""
    env = {**os.environ, "COLUMNS": "300"}
    proc = subprocess.Popen(
        [str(SKINLEARN), *args, "--live", "127.0.0.1:0"],
        cwd=cwd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env,
    )  # fmt: skip
    assert proc.stdout is not None
    lines = []
    for line in proc.stdout:
        lines.append(line)
        if m := re.search(r"live view on (ws://127\.0\.0\.1:\d+)", line):
            url = m.group(1)
            break
    else:
        proc.wait()
        raise AssertionError(
            f"no URL printed: {''.join(lines)} {proc.stderr.read() if proc.stderr else ''}"
        )
    client = subprocess.run(
        ["node", str(JS / "live_client.mjs"), url, str(seconds), mode],
        capture_output=True, text=True, timeout=seconds + 60,
    )  # fmt: skip
    out, err = proc.communicate(timeout=300)
    assert client.returncode == 0, client.stderr
    report: dict[str, Any] = json.loads(client.stdout)
    report["returncode"], report["stdout"], report["stderr"] = (
        proc.returncode,
        "".join(lines) + out,
        err,
    )
    return report


def _rate(s: dict[str, Any]) -> float:
    return (s["count"] - 1) / ((s["last_ns"] - s["first_ns"]) * 1e-9)


def test_record_live_serves_every_channel_at_its_rate(tmp_path: Path) -> None:
    _need_node()
    out = tmp_path / "live.mcap"
    r = _served(["record", "--duration", "5", "--no-warmup", "--out", str(out)], tmp_path, 60.0)
    assert r["returncode"] == 0, r["stdout"] + r["stderr"]
    src = read_session(out)
    file_topics = {c.topic: src.schemas[c.schema_id].name for c in src.channels.values()}
    channels, seen = r["channels"], r["seen"]
    # the file's channels, with the file's schema names, plus the scene
    recorded = {t.name: t.schema_name for t in schema.TOPICS}
    recorded |= {f"/mocap/{b}": "foxglove.PoseInFrame" for b in ("base", "tip")}
    assert {t: c["schemaName"] for t, c in channels.items()} == {
        **recorded,
        SCENE_TOPIC: "foxglove.SceneUpdate",
    }
    assert file_topics == recorded
    # every message decoded by its advertised schema
    for topic, s in seen.items():
        assert s["bad"] == 0 and s["error"] is None, (topic, s["error"])
    # the rates of the twin's streams: skin 250 Hz, mocap 120 Hz, ticks 85 Hz, scene ≤ 30 Hz
    rates = {"/skin": 250.0, "/mocap": 120.0, "/curvature": 120.0, "/mocap/base": 120.0,
             "/mocap/tip": 120.0, "/pwm": 85.0, "/tick": 85.0, "/twin/truth": 85.0}  # fmt: skip
    for topic, hz in rates.items():
        assert seen[topic]["count"] > 2 * hz, topic  # > 2 s of it
        assert _rate(seen[topic]) == pytest.approx(hz, rel=0.05), topic
    assert 10.0 < _rate(seen[SCENE_TOPIC]) <= 31.0
    assert seen["/events"]["last"]["kind"] == "stop"  # the session's end reached the viewer
    # the decoded messages are the session's: the scene's arcs, a tick, a skin frame
    scene = seen[SCENE_TOPIC]["last"]
    assert {e["id"] for e in scene["entities"]} == {"mocap", "truth"}
    assert all(e["frame_id"] == "mocap" and len(e["lines"][0]["points"]) == 17
               for e in scene["entities"])  # fmt: skip
    assert len(seen["/skin"]["last"]["adc"]) == 2
    # the layout's topics are all advertised (the controller's /control by `run`)
    assert layout_topics(layout_json()) - {CONTROL.name} <= set(channels)
    m = re.search(
        r"live view: (\d+) messages and (\d+) scene updates sent, (\d+) dropped", r["stdout"]
    )
    assert m is not None, r["stdout"]
    assert int(m.group(3)) == 0
    assert int(m.group(1)) == src.message_count  # every message the file has was served


def test_a_stalled_viewer_costs_no_tick_and_no_record(tmp_path: Path) -> None:
    _need_node()
    out = tmp_path / "stall.mcap"
    r = _served(["record", "--duration", "5", "--no-warmup", "--out", str(out)], tmp_path, 6.0,
                mode="stall")  # fmt: skip
    assert r["returncode"] == 0, r["stdout"] + r["stderr"]
    assert r["stalled"] is True
    src = read_session(out)
    summary = src.summary()
    assert summary["ended"] == "completed" and summary["ticks"] == 425
    assert src.complete and src.message_count == summary["messages"]
    received = sum(s["count"] for s in r["seen"].values())
    assert received < 0.5 * src.message_count  # the frozen viewer lost live messages …
    assert r["seen"]["/tick"]["count"] < 0.5 * 425  # … and ticks were not held up for it


def test_run_live_serves_the_controller_and_every_layout_topic(tmp_path: Path) -> None:
    _need_node()
    bundle = make_bundle(tmp_path / "b")
    out = tmp_path / "run.mcap"
    r = _served(["run", str(bundle), "--trajectory", "uni-high", "--duration", "5",
                 "--no-warmup", "--no-plot", "--out", str(out)], tmp_path, 60.0)  # fmt: skip
    assert r["returncode"] == 0, r["stdout"] + r["stderr"]
    channels, seen = r["channels"], r["seen"]
    assert layout_topics(layout_json()) <= set(channels)
    assert channels[CONTROL.name]["schemaName"] == CONTROL.schema_name
    assert seen[CONTROL.name]["bad"] == 0
    assert _rate(seen[CONTROL.name]) == pytest.approx(85.0, rel=0.05)
    theta = seen[CONTROL.name]["last"]["theta"]
    assert len(theta) == 3 and all(math.isfinite(x) for x in theta)
    ids = {e["id"] for e in seen[SCENE_TOPIC]["last"]["entities"]}
    assert ids == {"mocap", "estimate", "reference", "truth"}


def test_rig_emulate_live_serves_what_the_devices_send(tmp_path: Path) -> None:
    _need_node()
    r = _served(["rig", "emulate", "--duration", "6", "--command-port", "0", "--unicast",
                 "--write-rig", str(tmp_path / "emu.toml")], tmp_path, 3.0)  # fmt: skip
    assert r["returncode"] == 0, r["stdout"] + r["stderr"]
    seen = r["seen"]
    assert all(s["bad"] == 0 for s in seen.values()), seen
    assert _rate(seen["/skin"]) == pytest.approx(250.0, rel=0.05)
    assert _rate(seen["/mocap"]) == pytest.approx(120.0, rel=0.05)
    assert {e["id"] for e in seen[SCENE_TOPIC]["last"]["entities"]} == {"mocap", "truth"}
    assert "/tick" not in r["channels"]  # the emulator has no ticks

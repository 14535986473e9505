"""The runner on the twin: closed-loop tracking, the tick's data flow, the MCAP log, figures."""

from __future__ import annotations

import dataclasses
import gc
import math
import os
import signal
import time
from pathlib import Path

import numpy as np
import pytest
from stand_ins import TruthEstimator, twin_calibration
from test_control_fixtures import FakeRig, ScriptedEstimator, make_bundle

from skinlearn.calibrate.pwm_map import Calibration
from skinlearn.control.bundle import load_bundle
from skinlearn.control.config import NOMINAL_THETA, ControllerConfig
from skinlearn.control.runner import ControlPolicy, run_trajectory, session_config
from skinlearn.control.schema import CONTROL
from skinlearn.control.trajectory import PRESETS, tabulate
from skinlearn.frames import SkinFrame
from skinlearn.record.contract import ContractError
from skinlearn.record.inspect import read_session
from skinlearn.record.session import Session, SessionFault
from skinlearn.rig.base import RigError
from skinlearn.rig.sim import SimRig

CAL = twin_calibration()
PNG = b"\x89PNG\r\n\x1a\n"


def _rate(name: str) -> float:
    return 85.0 if name.startswith("uni") else 60.0


@pytest.mark.parametrize("name", sorted(PRESETS))
def test_presets_tracked_on_the_twin_with_a_perfect_estimator(name: str) -> None:
    """The twin's truth as q̂, the twin's pneumatics through the calibration, Θ̂(0) the
    paper's: 30 s including the adaptation transient (K̂ 0.1 → 1)."""
    rig = SimRig()
    cfg = ControllerConfig(warmup=False)
    r = run_trajectory(
        rig, TruthEstimator(rig), CAL, PRESETS[name], cfg, duration_s=30.0, rate_hz=_rate(name)
    )
    assert r.session.ended == "completed" and r.session.ticks == round(30 * _rate(name))
    assert r.rmse_tracking_truth_deg < 1.7
    assert abs(r.rmse_tracking_mocap_deg - r.rmse_tracking_truth_deg) < 0.05
    assert r.rmse_estimation_mocap_deg < 0.15  # truth vs mocap: noise and interpolation only
    assert 0.9 < r.theta_final[1] < 1.1  # K̂ found the calibrated K = 1
    assert r.saturated_fraction == 0.0


def test_tick_feeds_the_duty_in_force_and_the_newest_skin() -> None:
    """At tick k the estimator sees the command of tick k−1 (0 at tick 0) and the ADC counts
    of the newest frame, in the bundle's feature order."""
    rig = FakeRig()
    est = ScriptedEstimator(lambda k: 0.05, features=("skin_b", "pwm_a", "pwm_b", "skin_a"))
    loop_holder: list[ControlPolicy] = []
    r = run_trajectory(
        rig,
        est,
        CAL,
        PRESETS["bi-low"],
        ControllerConfig(warmup=False),
        duration_s=1.0,
        rate_hz=60.0,
        on_progress=loop_holder.append,
        progress_interval_s=0.0,
    )
    loop = loop_holder[-1]
    assert r.session.ticks == 60 == len(est.inputs)
    assert est.inputs[0][1:3] == [0.0, 0.0]
    for k in range(1, 60):
        assert est.inputs[k][1:3] == pytest.approx(list(loop.h_duty[k - 1, 0]))
        assert est.inputs[k][0] == 500.0 and est.inputs[k][3] == 500.0
    assert max(loop.h_duty[:, 0, 1]) > 0  # bi-low drives B while q̂ > q_d


def test_warmup_plays_the_papers_cycles_first() -> None:
    rig = FakeRig()
    est = ScriptedEstimator(lambda k: 0.0)
    cfg = ControllerConfig(warmup_interval_s=0.5)
    holder: list[ControlPolicy] = []
    r = run_trajectory(
        rig,
        est,
        CAL,
        PRESETS["uni-low"],
        cfg,
        duration_s=1.0,
        rate_hz=100.0,
        on_progress=holder.append,
        progress_interval_s=0.0,
    )
    loop = holder[-1]
    assert r.warmup_ticks == 400 and r.session.ticks == 500  # 8 intervals of 0.5 s, then 1 s
    d = loop.h_duty[:, 0]
    assert (d[0:50, 0] == 1.0).all() and (d[50:100] == 0).all()
    assert (d[100:150, 0] == 1.0).all() and (d[200:250, 1] == 1.0).all()
    assert (d[300:350, 1] == 1.0).all() and (d[350:400] == 0).all()
    assert np.isnan(loop.h_q_ref[:400]).all() and np.isfinite(loop.h_q_ref[400:]).all()


def test_session_file_holds_every_tick(tmp_path: Path) -> None:
    rig = SimRig()
    out = tmp_path / "run.mcap"
    r = run_trajectory(
        rig,
        TruthEstimator(rig),
        CAL,
        PRESETS["uni-high"],
        ControllerConfig(warmup_interval_s=0.25),
        duration_s=3.0,
        out=out,
        figures=tmp_path / "run",
        rate_hz=85.0,
    )
    src = read_session(out)
    assert src.complete
    ctl = [m for _, _, m in src.decoded(CONTROL.name)]
    assert len(ctl) == r.session.ticks == r.warmup_ticks + 255
    track = [c for c in ctl if c["phase"] == "track"]
    assert len(track) == 255 and track[0]["t_s"] == 0.0
    assert set(CONTROL.schema["required"]) <= set(track[10])
    assert track[10]["q_true_rad"] is not None and len(track[10]["theta"]) == 3
    assert track[10]["sigma_hat_rad"] == [None]  # a single model: no σ̂, one null per segment
    assert len(src.decoded("/pwm")) == r.session.ticks + 1  # every tick, and the final vent
    assert src.decoded("/pwm")[-1][2]["duty"] == [0.0, 0.0]
    assert len(src.decoded("/skin")) == r.session.skin_frames
    kinds = [e["kind"] for _, _, e in src.decoded("/events")]
    assert kinds[0] == "start" and kinds[-1] == "stop"
    meta = src.session_metadata()
    assert meta["kind"] == "control" and meta["trajectory"] == "uni-high"
    assert meta["controller_config"]["sigma"] == 0.05
    summary = src.summary()
    assert summary["ticks"] == r.session.ticks and summary["vent"] == "acknowledged"
    assert summary["rmse_tracking_mocap_deg"] == pytest.approx(r.rmse_tracking_mocap_deg)
    assert [a.name for a in src.attachments] == ["calibration.json"]
    assert len(r.figures) == 3
    for f in r.figures:
        assert Path(f).read_bytes()[:8] == PNG
    assert Path(r.figures[0]).name == "run-tracking.png"
    assert Path(r.figures[1]).name == "run-error.png"


def test_sigma_is_one_value_per_segment() -> None:
    """σ̂ per segment: none stays none, a single-target ensemble's one value stands for every
    segment, a list must have one per segment."""
    from skinlearn.control.runner import _per_segment_sigma

    assert _per_segment_sigma(None, 2) is None
    assert _per_segment_sigma(0.02, 3) == (0.02, 0.02, 0.02)
    assert _per_segment_sigma([0.01, 0.03], 2) == (0.01, 0.03)
    with pytest.raises(ValueError, match="3 σ̂ values for 2 segments"):
        _per_segment_sigma([0.1, 0.2, 0.3], 2)


def test_rmse_against_mocap_and_truth_on_a_known_offset() -> None:
    """An estimator that reads 2° high: estimation RMSE 2° against both truth and mocap."""
    rig = SimRig()
    truth = TruthEstimator(rig)
    est = ScriptedEstimator(lambda k: truth.step([]) + math.radians(2.0), features=())
    holder: list[ControlPolicy] = []
    r = run_trajectory(
        rig,
        est,
        CAL,
        PRESETS["uni-low"],
        ControllerConfig(warmup=False),
        duration_s=20.0,
        rate_hz=85.0,
        on_progress=holder.append,
    )
    assert r.rmse_estimation_truth_deg == pytest.approx(2.0, abs=1e-9)
    assert r.rmse_estimation_mocap_deg == pytest.approx(2.0, abs=0.1)
    # the loop tracks the estimate, so the true curvature sits ~2° under the reference
    loop = holder[-1]
    late = slice(10 * 85, 20 * 85)
    offset = np.degrees(np.mean(loop.h_q_true[late] - loop.h_q_ref[late]))
    assert offset == pytest.approx(-2.0, abs=0.3)


def test_onnx_bundle_runs_closed_loop_on_the_twin(tmp_path: Path) -> None:
    b = load_bundle(make_bundle(tmp_path / "b"))
    r = run_trajectory(
        SimRig(),
        b.estimator,
        b.calibration,
        PRESETS["uni-low"],
        dataclasses.replace(b.controller, warmup=False),
        duration_s=2.0,
    )
    assert r.session.ended == "completed" and r.rate_hz == 85.0 and r.session.ticks == 170
    assert math.isfinite(r.rmse_estimation_mocap_deg)


def test_real_calibration_file_drives_the_runner(tmp_path: Path) -> None:
    """A calibration as written to disk (JSON round trip) is what the runner uses."""
    path = CAL.save(tmp_path / "calibration.json")
    rig = SimRig()
    r = run_trajectory(
        rig,
        TruthEstimator(rig),
        Calibration.load(path),
        PRESETS["bi-high"],
        ControllerConfig(warmup=False),
        duration_s=10.0,
        rate_hz=60.0,
    )
    assert r.rmse_tracking_truth_deg < 2.5


def test_reference_is_checked_before_anything_moves() -> None:
    rig = FakeRig()
    from skinlearn.control.trajectory import TrajectoryError, parse_trajectory

    with pytest.raises(TrajectoryError, match="beyond the curvature limit"):
        run_trajectory(
            rig,
            ScriptedEstimator(lambda k: 0.0),
            CAL,
            parse_trajectory("1.5*sin(t)"),
            ControllerConfig(warmup=False),
            duration_s=5.0,
        )
    assert rig.commands == []  # the rig was never even connected


@pytest.mark.slow
@pytest.mark.parametrize("name", sorted(PRESETS))
def test_theta_bounded_over_120_s_with_noise_and_lag(name: str) -> None:
    """sources §2's condition (estimate = truth lagged 30 ms + 1° white noise), 120 s: Θ̂ stays
    within the bounds and near the nominal model; the tracking holds."""
    rate = _rate(name)
    rig = SimRig()
    est = TruthEstimator(rig, noise_rad=math.radians(1.0), lag_ticks=round(0.030 * rate))
    cfg = ControllerConfig(warmup=False)
    r = run_trajectory(rig, est, CAL, PRESETS[name], cfg, duration_s=120.0, rate_hz=rate)
    assert r.session.ended == "completed"
    for lo, a, b, hi in zip(cfg.theta_min, r.theta_min, r.theta_max, cfg.theta_max, strict=True):
        assert lo <= a <= b <= hi
    assert 0.9 < r.theta_final[1] < 1.1
    assert r.theta_final[2] < 3 * NOMINAL_THETA[2]
    assert r.theta_final[0] < 0.05  # m·L² relaxed from 0.6 towards ~0.002
    assert r.rmse_tracking_truth_deg < 1.2


def test_tabulated_reference_matches_the_ticks() -> None:
    t, q, _, _ = tabulate(PRESETS["uni-high"], 85.0, 2.0, 1.2)
    assert len(t) == 170 and t[-1] == pytest.approx(169 / 85)
    assert q[0] == pytest.approx(math.pi / 8 - math.pi / 9)


def test_a_failing_log_is_a_fault_and_vents(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    from skinlearn.record import session as engine
    from skinlearn.record.session import SessionFault
    from skinlearn.record.writer import SessionWriter

    calls = {"n": 0}
    limit = 50
    original = SessionWriter.write

    def write(self, topic, log_time_ns, data, publish_time_ns=None):  # type: ignore[no-untyped-def]
        calls["n"] += 1
        if calls["n"] > limit:
            raise OSError("No space left on device")
        original(self, topic, log_time_ns, data, publish_time_ns)

    monkeypatch.setattr(SessionWriter, "write", write)

    class PacedRig(FakeRig):  # sleeps a little per tick, as a real rig does, so the log runs
        def wait_until(self, t_ns: int) -> None:
            time.sleep(0.0005)
            super().wait_until(t_ns)

    rig = PacedRig()
    with pytest.raises(SessionFault, match="writing the session file failed"):
        run_trajectory(
            rig,
            ScriptedEstimator(lambda k: 0.1),
            CAL,
            PRESETS["uni-low"],
            ControllerConfig(warmup=False),
            duration_s=10.0,
            out=tmp_path / "x.mcap",
        )
    assert rig.closed and rig.commands[-1][1] == (0.0, 0.0)
    assert len(rig.commands) < 10 * 85  # stopped early, not at the end
    # found only when the file is finished: still a fault, after a completed trajectory
    monkeypatch.setattr(SessionWriter, "write", original)
    orig_drain = engine.SessionLog._drain

    def drain(self):  # type: ignore[no-untyped-def]
        if self._stop:
            self.error = OSError("No space left on device")
            return
        orig_drain(self)

    monkeypatch.setattr(engine.SessionLog, "_drain", drain)
    rig = FakeRig()
    with pytest.raises(SessionFault, match="writing the session file failed"):
        run_trajectory(
            rig,
            ScriptedEstimator(lambda k: 0.1),
            CAL,
            PRESETS["uni-low"],
            ControllerConfig(warmup=False),
            duration_s=1.0,
            out=tmp_path / "y.mcap",
        )
    assert rig.commands[-1][1] == (0.0, 0.0) and len(rig.commands) == 85 + 3


@pytest.mark.parametrize(
    ("spin_s", "expected"),
    [
        # asleep to the pre-warm (the frames so far taken, then the warm-up), asleep to the
        # deadline, the rest of the frames taken
        (0.0, [("wait", -500_000), ("read", -500_000), ("prewarm", -500_000), ("wait", 0),
               ("read", 0)]),
        # a spin shorter than the pre-warm lead: asleep to it, then busy
        (0.0002, [("wait", -500_000), ("read", -500_000), ("prewarm", -500_000),
                  ("wait", -200_000), ("spin", 0), ("read", 0)]),
        # a longer one: busy from 1 ms before the deadline, through the pre-warm
        (0.001, [("wait", -1_000_000), ("spin", -500_000), ("read", -500_000),
                 ("prewarm", -500_000), ("spin", 0), ("read", 0)]),
    ],
)  # fmt: skip
def test_tick_sleeps_prewarms_and_spins_in_order(
    spin_s: float, expected: list[tuple[str, int]]
) -> None:
    calls: list[tuple[str, int]] = []

    class Recording(FakeRig):
        def wait_until(self, t_ns: int) -> None:
            calls.append(("wait", t_ns))
            super().wait_until(t_ns)

        def spin_until(self, t_ns: int) -> None:
            calls.append(("spin", t_ns))
            super().wait_until(t_ns)

        def _read_skin(self) -> list[SkinFrame]:
            calls.append(("read", self.t))
            return super()._read_skin()

    rig = Recording()
    cfg = ControllerConfig(warmup=False, prewarm_lead_s=0.0005, spin_s=spin_s)
    ref = tabulate(PRESETS["uni-low"], 85.0, 1.0, cfg.curvature_limit_rad)
    policy = ControlPolicy(ScriptedEstimator(lambda k: 0.0), CAL, cfg, ref, 85.0)
    policy.prewarm = lambda: calls.append(("prewarm", rig.t))  # type: ignore[method-assign]
    rig.connect()
    session_cfg = session_config(cfg, 85.0, rig.info.skin_rate_hz)
    policy.start(rig, session_cfg)
    loop = Session(rig, policy, session_cfg)
    loop.start()
    loop.tick(0)
    calls.clear()
    loop.tick(1)
    deadline = loop.t0_ns + round(loop.period_ns)
    got = [(kind, t - deadline) for kind, t in calls]
    assert got == expected


def test_a_real_time_session_collects_garbage_between_ticks_only(tmp_path: Path) -> None:
    """On a real-time rig the collector does not start on its own during the session (it
    would pause a tick); the young generations are collected once after every tick, and the
    collector is back on afterwards. A rig on virtual time keeps the automatic collector."""
    seen: list[bool] = []
    young: list[int] = []

    def note(phase: str, info: dict[str, int]) -> None:
        if phase == "start" and info["generation"] == 1:
            young.append(1)

    class WallClock(FakeRig):
        realtime = True

    est = ScriptedEstimator(lambda k: (seen.append(gc.isenabled()), 0.0)[1])
    assert gc.isenabled()
    gc.callbacks.append(note)
    try:
        run_trajectory(WallClock(), est, CAL, PRESETS["uni-low"], ControllerConfig(warmup=False),
                       duration_s=0.5, out=tmp_path / "rt.mcap")  # fmt: skip
    finally:
        gc.callbacks.remove(note)
    assert gc.isenabled()
    assert len(seen) == 42 and not any(seen)  # round(0.5 s × 85 Hz) ticks
    assert len(young) >= 42
    seen.clear()
    run_trajectory(FakeRig(), est, CAL, PRESETS["uni-low"], ControllerConfig(warmup=False),
                   duration_s=0.5, out=tmp_path / "virtual.mcap")  # fmt: skip
    assert len(seen) == 42 and all(seen)

    class Stops(WallClock):  # the skin stream stops: a fault ends the session
        def __init__(self) -> None:
            super().__init__(skin_stops_ns=100_000_000)

    with pytest.raises(SessionFault):
        run_trajectory(Stops(), est, CAL, PRESETS["uni-low"], ControllerConfig(warmup=False),
                       duration_s=0.5, out=tmp_path / "fault.mcap")  # fmt: skip
    assert gc.isenabled()


def test_frames_taken_ahead_of_a_deadline_reach_the_file_when_a_signal_ends_the_tick(
    tmp_path: Path,
) -> None:
    """The frames taken at the pre-warm are the tick's: SIGTERM between the pre-warm and the
    deadline ends the session, and every frame the rig handed over is in the file."""

    class SignalBeforeADeadline(FakeRig):
        realtime = True
        taken = 0

        def _read_skin(self) -> list[SkinFrame]:
            frames = super()._read_skin()
            self.taken += len(frames)
            self.just_read = bool(frames)
            return frames

        def wait_until(self, t_ns: int) -> None:
            ahead = t_ns - self.t == 500_000  # from the pre-warm to the deadline
            if ahead and getattr(self, "just_read", False) and len(self.commands) > 5:
                os.kill(os.getpid(), signal.SIGTERM)
            super().wait_until(t_ns)

    rig = SignalBeforeADeadline()
    out = tmp_path / "sig.mcap"
    r = run_trajectory(rig, ScriptedEstimator(lambda k: 0.0), CAL, PRESETS["uni-low"],
                       ControllerConfig(warmup=False), duration_s=2.0, out=out)  # fmt: skip
    assert r.session.ended == "interrupted" and r.session.signal == "SIGTERM"
    assert 0 < r.session.ticks < 20
    assert rig.taken > 0 and len(read_session(out).decoded("/skin")) == rig.taken


def test_a_rig_that_cannot_connect_leaves_no_file(tmp_path: Path) -> None:
    class Unplugged(FakeRig):
        def connect(self) -> None:
            raise RigError("/dev/ttyACM9", "cannot open serial port: no such file")

    out = tmp_path / "run.mcap"
    with pytest.raises(RigError, match="ttyACM9"):
        est = ScriptedEstimator(lambda k: 0.0)
        run_trajectory(
            Unplugged(),
            est,
            CAL,
            PRESETS["uni-low"],
            ControllerConfig(warmup=False),
            duration_s=1.0,
            rate_hz=85.0,
            out=out,
        )
    assert not out.exists()


def test_a_bundle_the_rig_cannot_feed_is_refused_after_connect_and_vents(tmp_path: Path) -> None:
    rig = FakeRig()
    est = ScriptedEstimator(lambda k: 0.0, features=("pwm_a", "skin_c"))
    with pytest.raises(ContractError, match="skin_c"):
        run_trajectory(
            rig,
            est,
            CAL,
            PRESETS["uni-low"],
            ControllerConfig(warmup=False),
            duration_s=1.0,
            rate_hz=85.0,
            out=tmp_path / "run.mcap",
        )
    assert rig.closed and not (tmp_path / "run.mcap").exists()

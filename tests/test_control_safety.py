"""Faults: the skin watchdog, non-finite estimates, the curvature limit, Ctrl-C, device loss,
and the PWM clamp under any input."""

from __future__ import annotations

import contextlib
import math
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from stand_ins import TruthEstimator, twin_calibration
from test_control_fixtures import FakeRig, ScriptedEstimator

from skinlearn.control.config import ControllerConfig
from skinlearn.control.runner import run_trajectory
from skinlearn.control.trajectory import PRESETS
from skinlearn.frames import SkinFrame
from skinlearn.record.inspect import read_session
from skinlearn.record.session import SessionFault
from skinlearn.rig.base import DeviceLost, clamp_duty
from skinlearn.rig.sim import SimRig

CAL = twin_calibration()
FRAME_NS = 4_000_000  # the skin board's 250 Hz
CFG = ControllerConfig(warmup=False)
RATE = 85.0
PERIOD_NS = 1e9 / RATE


def _vent_index(commands: list[tuple[int, tuple[float, ...]]], after_ns: int) -> int:
    """Index of the first all-zero command at or after ``after_ns``."""
    for i, (t, duty) in enumerate(commands):
        if t >= after_ns and all(d == 0.0 for d in duty):
            return i
    raise AssertionError("never vented")


class DroppingSimRig(SimRig):
    """The twin, with the skin stream cut at ``stop_ns``."""

    def __init__(self, stop_ns: int) -> None:
        super().__init__()
        self.stop_ns = stop_ns
        self.commands: list[tuple[int, tuple[float, ...]]] = []
        self.last_frame_ns = 0

    def _read_skin(self) -> list[SkinFrame]:
        frames = [f for f in super()._read_skin() if f.host_time_ns < self.stop_ns]
        if frames:
            self.last_frame_ns = frames[-1].host_time_ns
        return frames

    def _send_pwm(self, duty: tuple[float, ...]) -> tuple[float, ...]:
        sent = super()._send_pwm(duty)
        self.commands.append((self.now_ns(), sent))
        return sent


@pytest.mark.parametrize("stop_s", [1.0, 1.0031, 1.0117, 2.5])
def test_skin_stream_stops_vent_within_two_ticks(stop_s: float, tmp_path: Path) -> None:
    rig = DroppingSimRig(round(stop_s * 1e9))
    est = TruthEstimator(rig)
    with pytest.raises(SessionFault, match="skin board: no skin frame for") as e:
        run_trajectory(
            rig, est, CAL, PRESETS["uni-high"], CFG, duration_s=5.0, out=tmp_path / "s.mcap"
        )
    assert e.value.kind == "skin_timeout"
    # Ticks after the first missing frame was due (4 ms after the last one): the vent is on
    # the second of them at the latest.
    t0 = rig.commands[1][0]  # the first tick's command (commands[0] is connect's vent)
    due = rig.last_frame_ns + FRAME_NS
    ticks_after = [t for t, _ in rig.commands[1:] if t > due]
    vent = _vent_index(rig.commands, rig.last_frame_ns)
    assert rig.commands[vent][0] <= ticks_after[1]
    assert rig.commands[vent][0] - t0 < (stop_s + 2.1 / RATE) * 1e9 + FRAME_NS
    assert all(d == 0.0 for _, duty in rig.commands[vent:] for d in duty)
    assert e.value.result.session.ended == "fault" and e.value.kind == "skin_timeout"
    events = [m for _, _, m in read_session(tmp_path / "s.mcap").decoded("/events")]
    assert any(ev["kind"] == "fault" and ev["device"] == "skin board" for ev in events)


def test_skin_watchdog_on_the_fake_rig_counts_ticks() -> None:
    """Frames every 4 ms stop at 300 ms (the frame due then never comes); ticks every
    11.76 ms from t₀ = 2.94 ms (the first frame's arrival): 297.1 ms sees the 296 ms frame,
    308.8 ms sees nothing but is within the timeout, 320.6 ms vents — the second tick after
    the stop."""
    rig = FakeRig(skin_stops_ns=300_000_000)
    est = ScriptedEstimator(lambda k: 0.1)
    with pytest.raises(SessionFault) as e:
        run_trajectory(rig, est, CAL, PRESETS["uni-low"], CFG, duration_s=2.0)
    tick_times = [t for t, _ in rig.commands[1:]]
    after = [t for t in tick_times if t > 300_000_000]
    vent = _vent_index(rig.commands, 296_000_000)
    assert rig.commands[vent][0] == after[1] == 320_588_235
    assert "(> 15.8 ms) at tick 27" in str(e.value)


def test_one_late_skin_frame_does_not_trip_the_watchdog() -> None:
    """A 14 ms gap (three frames late, then the stream resumes) passes; 16 ms would not."""

    class Gappy(FakeRig):
        def wait_until(self, t_ns: int) -> None:
            super().wait_until(t_ns)
            self._skin = [f for f in self._skin if not 500e6 < f.host_time_ns < 514e6]

    rig = Gappy()
    r = run_trajectory(rig, ScriptedEstimator(lambda k: 0.1), CAL, PRESETS["uni-low"], CFG,
                    duration_s=2.0)  # fmt: skip
    assert r.session.ended == "completed"


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_non_finite_estimate_vents_in_the_same_tick(bad: float) -> None:
    rig = FakeRig()
    est = ScriptedEstimator(lambda k: bad if k == 40 else 0.1)
    with pytest.raises(SessionFault, match="estimator: estimate not finite at tick 40") as e:
        run_trajectory(rig, est, CAL, PRESETS["uni-high"], CFG, duration_s=2.0)
    assert e.value.kind == "non_finite"
    # commands: connect's vent, ticks 0..39 driving, then tick 40 vents, then close vents
    assert len(rig.commands) == 1 + 40 + 1 + 1
    assert any(d > 0 for d in rig.commands[40][1])
    assert rig.commands[41][1] == (0.0, 0.0) and rig.commands[42][1] == (0.0, 0.0)
    assert rig.closed and e.value.stats.fault_tick == 40


def test_curvature_limit_vents() -> None:
    rig = FakeRig()
    est = ScriptedEstimator(lambda k: 0.1 + 0.05 * k)  # runs away past 70°
    with pytest.raises(
        SessionFault, match=r"estimated curvature 7\d\.\d° beyond the limit ±70\.0°"
    ):
        run_trajectory(rig, est, CAL, PRESETS["uni-low"], CFG, duration_s=2.0)
    assert rig.commands[-1][1] == (0.0, 0.0) and rig.commands[-2][1] == (0.0, 0.0)


def test_torque_not_finite_vents() -> None:
    """The paper's law with a huge Θ̂ and a huge error overflows the torque: a fault, vented."""
    cfg = ControllerConfig.paper(warmup=False, theta0=(1e308, 1e308, 1e308))
    rig = FakeRig()
    with pytest.raises(SessionFault, match="controller: torque not finite at tick 0"):
        run_trajectory(
            rig, ScriptedEstimator(lambda k: 1.0), CAL, PRESETS["bi-low"], cfg, duration_s=1.0
        )
    assert rig.commands[-1][1] == (0.0, 0.0)


def test_ctrl_c_vents_and_finishes(tmp_path: Path) -> None:
    rig = FakeRig()

    def script(k: int) -> float:
        if k == 30:
            raise KeyboardInterrupt
        return 0.1

    result = run_trajectory(
        rig,
        ScriptedEstimator(script),
        CAL,
        PRESETS["uni-low"],
        CFG,
        duration_s=5.0,
        out=tmp_path / "i.mcap",
    )
    assert result.session.ended == "interrupted" and result.session.ticks == 30
    # the engine's vent, then the rig's own on close
    assert any(d > 0 for d in rig.commands[-3][1])
    assert rig.commands[-2][1] == rig.commands[-1][1] == (0.0, 0.0)
    assert result.session.vent == "acknowledged" and result.session.signal == "SIGINT"
    src = read_session(tmp_path / "i.mcap")
    assert src.complete
    assert [m["kind"] for _, _, m in src.decoded("/events")][-1] == "interrupted"


def test_device_loss_vents_and_names_the_device() -> None:
    class LosingRig(FakeRig):
        def read_skin(self) -> list[SkinFrame]:
            if self.t > 500_000_000:
                raise DeviceLost("/dev/ttyACM0", "port vanished")
            return super().read_skin()

    rig = LosingRig()
    with pytest.raises(SessionFault, match="/dev/ttyACM0: port vanished; vented"):
        run_trajectory(
            rig, ScriptedEstimator(lambda k: 0.1), CAL, PRESETS["uni-low"], CFG, duration_s=2.0
        )
    assert rig.closed and rig.commands[-1][1] == (0.0, 0.0)


def test_no_skin_frames_at_all_is_a_fault() -> None:
    rig = FakeRig(skin_stops_ns=0)
    with pytest.raises(SessionFault, match=r"no skin frame within 0\.5 s of starting"):
        run_trajectory(
            rig, ScriptedEstimator(lambda k: 0.0), CAL, PRESETS["uni-low"], CFG, duration_s=1.0
        )
    assert all(duty == (0.0, 0.0) for _, duty in rig.commands)


@given(
    d=st.lists(st.floats(allow_nan=True, allow_infinity=True), min_size=2, max_size=2),
    m=st.floats(0.01, 1.0),
)
def test_clamp_pwm_bounds_anything(d: list[float], m: float) -> None:
    out = clamp_duty(d, m, len(d))
    assert all(0.0 <= x <= m for x in out)
    assert all(o == 0.0 for o, x in zip(out, d, strict=True) if not x > 0)


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    estimates=st.lists(
        st.one_of(st.floats(-1.3, 1.3), st.floats(allow_nan=True, allow_infinity=True)),
        min_size=5, max_size=40,
    ),
    max_duty=st.floats(0.05, 1.0),
    kd=st.floats(0.0, 50.0),
    theta0=st.tuples(st.floats(1e-4, 1.0), st.floats(0.05, 5.0), st.floats(0.01, 1.0)),
    paper=st.booleans(),
    traj=st.sampled_from(sorted(PRESETS)),
)  # fmt: skip
def test_pwm_never_above_the_clamp(
    estimates: list[float], max_duty: float, kd: float,
    theta0: tuple[float, float, float], paper: bool, traj: str,
) -> None:  # fmt: skip
    """Whatever the estimator says and however the law is tuned: every duty sent is within
    [0, max_duty], and at most one compartment is driven at a time."""
    base = ControllerConfig.paper() if paper else ControllerConfig()
    cfg = base.__class__(
        **{**base.__dict__, "warmup": False, "max_duty": max_duty, "kd": kd, "theta0": theta0}
    )
    rig = FakeRig(max_duty=1.0)  # the rig's own clamp must not be what saves us
    est = ScriptedEstimator(lambda k: estimates[k % len(estimates)])
    with contextlib.suppress(SessionFault):
        run_trajectory(rig, est, CAL, PRESETS[traj], cfg, duration_s=len(estimates) / RATE)
    assert rig.commands
    for _, duty in rig.commands:
        assert all(0.0 <= x <= max_duty for x in duty), duty
        assert min(duty) == 0.0


@settings(max_examples=200, deadline=None)
@given(
    tau=st.one_of(st.floats(-3, 3), st.floats(allow_nan=True, allow_infinity=True)),
    coef=st.tuples(st.floats(0.0, 0.2), st.floats(0.0, 2.0), st.floats(-1.0, 1.0),
                   st.floats(-1.0, 1.0)),
    t_max=st.floats(0.1, 2.0),
    max_duty=st.floats(0.1, 1.0),
)  # fmt: skip
def test_fast_torque_map_equals_the_calibrations(
    tau: float, coef: tuple[float, ...], t_max: float, max_duty: float
) -> None:
    """TorqueToDuty (Horner on floats) gives exactly what Calibration.duty_for_torque gives."""
    import dataclasses

    from skinlearn.control.actuation import TorqueToDuty

    a = dataclasses.replace(CAL.compartments["A"], torque_to_duty=coef, torque_max_nm=t_max)
    cal = dataclasses.replace(CAL, compartments={"A": a, "B": CAL.compartments["B"]},
                              max_duty=max_duty)  # fmt: skip
    (a1, b1), s1 = TorqueToDuty(cal)(tau)
    (a2, b2), s2 = cal.duty_for_torque(tau)
    assert s1 == s2
    assert a1 == pytest.approx(a2, rel=1e-12, abs=1e-15) and b1 == pytest.approx(b2, rel=1e-12)
    (da, db), sat = TorqueToDuty(CAL)(tau)
    (ea, eb), sat2 = CAL.duty_for_torque(tau)
    assert sat == sat2 and da == pytest.approx(ea, rel=1e-12) and db == pytest.approx(eb, rel=1e-12)

"""The whole twin: determinism, streams and their timing, warm-up, motion capture."""

import dataclasses
import itertools
import math
from pathlib import Path

import numpy as np
import pytest

from skinlearn.frames import U32, unwrap_u32
from skinlearn.kinematics import curvature_from_poses
from skinlearn.record.inspect import read_session
from skinlearn.record.patterns import PatternConfig, generate
from skinlearn.record.session import SessionConfig, record
from skinlearn.record.trace import session_trace
from skinlearn.rig.sim import SimRig
from skinlearn.sim.config import MocapConfig, SkinBoardConfig, SkinConfig, TwinConfig
from skinlearn.sim.twin import Twin

S = 1_000_000_000


def drive(twin: Twin, seconds: float, duty=(0.5, 0.0)) -> None:
    twin.set_duty(*duty)
    twin.advance(twin.t_ns + round(seconds * S))


def test_same_seed_bit_identical_and_other_seed_differs() -> None:
    outs = []
    for seed in (3, 3, 4):
        twin = Twin(TwinConfig(seed=seed))
        for k in range(6):
            drive(twin, 0.7, (0.2 * k % 1.0, 0.1 * k))
        outs.append((list(twin.skin_out), list(twin.mocap_out), twin.q))
    assert outs[0] == outs[1]
    assert outs[0][0] != outs[2][0]


def test_stream_rates_and_device_clock() -> None:
    cfg = TwinConfig(skin_board=SkinBoardConfig(device_clock_start_us=U32 - 1_000_000))
    twin = Twin(cfg)
    drive(twin, 10.0)
    skin = list(twin.skin_out)
    assert len(skin) == pytest.approx(2500, abs=1)
    assert len(twin.mocap_out) == pytest.approx(1200, abs=1)
    # u16 sequence increments by one (mod 2^16)
    seqs = np.array([s.seq for s in skin])
    assert np.all((np.diff(seqs) % 65536) == 1)
    # the device clock wraps within this run, and unwraps to 4000 µs steps (+30 ppm)
    raw = [s.device_time_us for s in skin]
    assert min(raw) < 1_000_000 and max(raw) > U32 - 1_000_000
    unwrapped, prev = [], None
    for r in raw:
        prev = unwrap_u32(prev, r)
        unwrapped.append(prev)
    steps = np.diff(unwrapped)
    assert steps.min() >= 4000 and steps.max() <= 4001
    # host arrival is after sampling, in order
    host = np.array([s.host_time_ns for s in skin])
    assert np.all(np.diff(host) >= 0)


def test_frames_are_readable_only_after_they_arrive() -> None:
    rig = SimRig()
    with rig:
        rig.wait_until(S // 1000 * 2)  # 2 ms: the first sample (t = 0) is still on the wire
        assert rig.read_skin() == []
        rig.wait_until(S // 1000 * 10)
        frames = rig.read_skin()
        assert len(frames) >= 1 and all(f.host_time_ns <= rig.now_ns() for f in frames)
        assert rig.read_skin() == []


def test_pwm_is_clamped() -> None:
    rig = SimRig(max_duty=0.6)
    with rig:
        rig.set_pwm((0.9, float("nan")))
        assert rig.duty == (0.6, 0.0)
        with pytest.raises(ValueError, match="2 PWM duties"):
            rig.set_pwm((0.1,))
    assert rig.duty == (0.0, 0.0)  # closing vents


def test_positive_curvature_from_compartment_a() -> None:
    twin = Twin()
    drive(twin, 3.0, (0.8, 0.0))
    assert twin.q > 0.5
    drive(twin, 3.0, (0.0, 0.0))  # vented: returns to within the friction band
    assert abs(twin.q) < 0.01
    drive(twin, 3.0, (0.0, 0.8))
    assert twin.q < -0.4


def test_mocap_curvature_matches_truth_and_reports_latency(tmp_path: Path) -> None:
    cfg = TwinConfig(mocap=MocapConfig(loss_interval_s=1e9))
    rig = SimRig(cfg)
    schedule = generate(PatternConfig(kind="bi", duration_s=20, warmup=False))
    record(rig, schedule, tmp_path / "m.mcap", SessionConfig(rate_hz=100.0))
    trace = session_trace(tmp_path / "m.mcap")
    # compare mocap curvature with the truth at mid-exposure (host time minus latency)
    latency = cfg.mocap.latency_s + cfg.mocap.network_s
    truth = np.interp(trace.mocap_t - latency, trace.tick_t, trace.tick_q)
    err = np.degrees(trace.mocap_q - truth)[50:]
    assert np.sqrt(np.mean(err**2)) < 0.5
    assert not np.isnan(trace.mocap_q).any()


def test_tracking_loss_repeats_last_pose_with_valid_false() -> None:
    cfg = TwinConfig(mocap=MocapConfig(loss_interval_s=2.0, loss_duration_s=0.3))
    twin = Twin(cfg)
    drive(twin, 30.0, (0.7, 0.0))
    frames = list(twin.mocap_out)
    lost = [f for f in frames if not f.body("tip").valid]
    assert 0.02 < len(lost) / len(frames) < 0.4
    for prev, cur in itertools.pairwise(frames):
        tip = cur.body("tip")
        if not tip.valid and prev.body("tip").valid:
            assert tip.position_m == prev.body("tip").position_m
            assert tip.orientation == prev.body("tip").orientation
    nums = [f.frame_number for f in frames]
    assert nums == list(range(nums[0], nums[0] + len(nums)))


def test_mount_pose_is_arbitrary_but_curvature_is_exact() -> None:
    quiet = MocapConfig(
        position_noise_m=0.0,
        orientation_noise_rad=0.0,
        loss_interval_s=1e9,
        mount_yaw_rad=2.1,
        mount_tilt_rad=0.3,
    )
    twin = Twin(TwinConfig(mocap=quiet))
    for q in (-0.9, 0.0, 0.4, 1.2):
        (_, bq), (tp, tq) = twin.mocap.true_poses([q])
        assert curvature_from_poses(bq, tq, twin.normal_in_base) == pytest.approx(q, abs=1e-12)
        assert math.dist(tp, quiet.mount_position_m) <= twin.cfg.segment.length_m + 1e-12


def plateau_reading(skin: list, t_start: float, t_end: float) -> float:
    """Mean skin-A counts of the frames received within (t_start, t_end) s of twin time."""
    return float(np.mean([m["adc"][0] for t, _, m in skin if t_start < t * 1e-9 < t_end]))


def test_warmup_removes_first_cycle_effect(tmp_path: Path) -> None:
    """Identical inflation cycles: the first reads high; after the warm-up they agree."""
    board = SkinBoardConfig(adc_noise_counts=0.0)
    cfg = TwinConfig(
        initial_cycles=0.0, skin_board=board, skin_a=SkinConfig(drift_per_sqrt_hour=0.0)
    )
    schedule = generate(
        PatternConfig(
            kind="steps",
            levels=1,
            level_min=1.0,
            level_max=1.0,
            hold_max_s=5.0,
            duration_s=40.0,
            warmup=True,
        )
    )
    record(SimRig(cfg), schedule, tmp_path / "w.mcap", SessionConfig(rate_hz=100.0))
    trace = read_session(tmp_path / "w.mcap").decoded("/skin")
    # plateaus of A's inflation: warm-up cycles at 0-5 and 10-15 s; later steps at 40-45, 50-55
    first = plateau_reading(trace, 4.0, 5.0)
    second = plateau_reading(trace, 14.0, 15.0)
    after = [plateau_reading(trace, t + 4.0, t + 5.0) for t in (40.0, 50.0, 60.0)]
    assert first - after[0] > 8  # counts: the fresh skin reads high
    assert first - second > 2 * abs(after[0] - after[1])
    assert max(after) - min(after) < 1.5  # counts: gone after the warm-up


def test_config_changes_reach_the_physics() -> None:
    base = TwinConfig()
    stiff = dataclasses.replace(
        base, segment=dataclasses.replace(base.segment, stiffness_nm_per_rad=2.1)
    )
    qs = []
    for cfg in (base, stiff):
        twin = Twin(cfg)
        drive(twin, 3.0, (0.8, 0.0))
        qs.append(twin.q)
    assert qs[1] == pytest.approx(qs[0] / 2, rel=0.05)

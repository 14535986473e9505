"""n segments end to end on the twin: the twin's segments, skins and ring bodies, the n
references, and the controller closing its loop on motion capture (``skinlearn sim control``)."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
from installed_cli import skinlearn
from stand_ins import twin_calibration

from skinlearn.control import pcc
from skinlearn.control.config import NOMINAL_THETA, ControllerConfig
from skinlearn.control.estimator import MocapFeedback
from skinlearn.control.runner import run_trajectory
from skinlearn.control.trajectory import (
    PRESETS,
    Segments,
    TrajectoryError,
    parse_trajectory,
    tabulate,
)
from skinlearn.kinematics import segment_curvatures
from skinlearn.rig.sim import SimRig
from skinlearn.sim.config import MocapConfig, SegmentConfig, TwinConfig
from skinlearn.sim.twin import Twin

QUIET = MocapConfig(position_noise_m=0.0, orientation_noise_rad=0.0, loss_interval_s=1e9)


# -- the twin --------------------------------------------------------------------------------
@pytest.mark.parametrize("mounting", ["table", "hanging", "tilt"])
def test_ring_bodies_give_each_segments_curvature(mounting: str) -> None:
    """Consecutive ring bodies → each segment's q exactly (noise off), at any mounting; the
    rings lie on the arcs' ends (chord lengths)."""
    twin = Twin(TwinConfig(segments=3, mounting=mounting, tilt_rad=2.0, mocap=QUIET))
    assert twin.mocap.names == ("base", "ring1", "ring2", "tip")
    L = twin.cfg.segment.length_m
    for q in ([0.3, -0.5, 0.9], [0.0, 0.0, 0.0], [1.1, 0.2, -1.0]):
        poses = twin.mocap.true_poses(q)
        got = segment_curvatures([o for _, o in poses], twin.normal_in_base)
        assert got == pytest.approx(q, abs=1e-12)
        for (p0, _), (p1, _), qi in zip(poses, poses[1:], q, strict=False):
            chord = L if qi == 0 else 2 * L * math.sin(qi / 2) / qi
            assert math.dist(p0, p1) == pytest.approx(chord, rel=1e-12)


def test_hanging_base_tangent_points_down_in_the_mocap_world() -> None:
    twin = Twin(TwinConfig(segments=2, mounting="hanging", mocap=QUIET))
    (base, _), _, (tip, _) = twin.mocap.true_poses([0.0, 0.0])
    drop = np.subtract(tip, base)
    assert drop[1] == pytest.approx(-2 * twin.cfg.segment.length_m, abs=1e-12)  # Motive y up


def test_two_segment_twin_sags_under_gravity_and_settles_at_the_model_statics() -> None:
    """Hanging and tilted by 90°, no pressure: gravity bends the segments until
    K q + G(q) = 0 (the controller's model, from the same chain); on a table it stays
    straight."""
    seg = SegmentConfig()
    for mounting, tilt in (("tilt", math.pi / 2), ("table", 0.0)):
        twin = Twin(TwinConfig(segments=2, mounting=mounting, tilt_rad=tilt))
        twin.advance(3_000_000_000)
        q = twin.state.q_seg
        theta = (twin.m_l2, seg.stiffness_nm_per_rad, seg.damping_nms_per_rad) * 2
        g = pcc.gravity(twin.chain, theta, list(q))
        if mounting == "table":
            assert q == (0.0, 0.0)
        else:
            assert min(abs(x) for x in q) > 1e-3  # it sags
            resid = [seg.stiffness_nm_per_rad * x + gi for x, gi in zip(q, g, strict=True)]
            assert max(abs(r) for r in resid) < 1e-6


def test_each_skin_sees_its_segment_and_a_fraction_of_its_neighbours() -> None:
    twin = Twin(TwinConfig(segments=3, skin_coupling=0.1))
    assert tuple(twin.skins) == ("A1", "B1", "A2", "B2", "A3", "B3")
    assert twin.cfg.skin_board.channels == twin.cfg.compartments
    q = [0.2, -0.4, 0.6]
    assert twin.skin_bend(q, 0) == pytest.approx(0.2 + 0.1 * -0.4)
    assert twin.skin_bend(q, 1) == pytest.approx(-0.4 + 0.1 * (0.2 + 0.6))
    assert twin.skin_bend(q, 2) == pytest.approx(0.6 + 0.1 * -0.4)


def test_inflating_segment_two_bends_segment_two_and_moves_its_skin() -> None:
    rig = SimRig(TwinConfig(segments=2))
    assert rig.info.compartments == ("A1", "B1", "A2", "B2")
    with rig:
        rig.set_pwm((0.0, 0.0, 0.8, 0.0))
        rig.wait_until(3_000_000_000)
        truth = rig.ground_truth()
        frames = rig.read_skin()
    q = truth["curvatures_rad"]
    assert isinstance(q, list) and abs(q[0]) < 0.01 and q[1] > 0.4
    adc = np.array([f.adc for f in frames[-50:]], dtype=float).mean(axis=0)
    rest = np.array([f.adc for f in frames[:5]], dtype=float).mean(axis=0)
    assert adc[2] - rest[2] > 20  # A2 stretched
    assert abs(adc[0] - rest[0]) < adc[2] - rest[2]  # A1 sees only the coupling


# -- references ------------------------------------------------------------------------------
def test_presets_on_every_segment_are_a_quarter_period_apart() -> None:
    traj = parse_trajectory("bi-high", 2)
    assert isinstance(traj, Segments) and traj.n == 2
    t, q, qd, _ = tabulate(traj, 100.0, 10.0, 1.2)
    single = PRESETS["bi-high"].sample(t)[0]
    assert q[:, 0] == pytest.approx(single, abs=1e-15)
    assert q[:, 1] == pytest.approx(PRESETS["bi-high"].sample(t - 2.0)[0], abs=1e-15)  # T/4 = 2 s
    assert np.abs(qd).max() > 0


def test_s_bend_bends_the_segments_oppositely() -> None:
    _, q, _, _ = tabulate(parse_trajectory("s-bend", 2), 85.0, 12.0, 1.2)
    assert np.array_equal(q[:, 1], -q[:, 0])
    assert math.degrees(q[:, 0].max()) == pytest.approx(40.0, abs=0.05)


def test_per_segment_expressions_and_csv(tmp_path: Path) -> None:
    traj = parse_trajectory("0.1*sin(t); -0.2", 2)
    ref = traj.at(1.0)
    assert ref.q == pytest.approx((0.1 * math.sin(1.0), -0.2), abs=1e-12)
    csv = tmp_path / "two.csv"
    csv.write_text("t_s,q1_deg,q2_deg\n0,0,0\n1,10,-5\n2,20,-10\n3,30,-15\n")
    _, q, _, _ = tabulate(parse_trajectory(str(csv), 2), 10.0, 3.0, 1.2)
    assert math.degrees(q[15, 0]) == pytest.approx(15.0, abs=1e-9)
    assert math.degrees(q[15, 1]) == pytest.approx(-7.5, abs=1e-9)
    with pytest.raises(TrajectoryError, match="need 2 expressions separated by ';'"):
        parse_trajectory("0.1*sin(t)", 2)
    bad = tmp_path / "one.csv"
    bad.write_text("t_s,q_deg\n0,0\n1,1\n")
    with pytest.raises(TrajectoryError, match="'q1_deg' … 'q2_deg'"):
        parse_trajectory(str(bad), 2)


# -- closing the loop ------------------------------------------------------------------------
def test_two_segments_hanging_track_on_mocap_with_bounded_theta() -> None:
    """n = 2 hanging, uni-high on both segments (phase-shifted), mocap as the estimate:
    both segments track well below the paper's single-segment 4.09° within 20 s (Θ̂ from the
    nominal mass, K̂ and D̂ from the paper's start) and Θ̂ stays in its box."""
    twin_cfg = TwinConfig(segments=2, mounting="hanging", seed=3)
    cfg = ControllerConfig(warmup=False).with_geometry((0.124, 0.124), "hanging")
    assert cfg.theta0[0] == NOMINAL_THETA[0] and cfg.theta_max[0] == 10 * NOMINAL_THETA[0]
    assert cfg.gamma[0] == pytest.approx(1.2 * NOMINAL_THETA[0] / NOMINAL_THETA[1])
    assert ControllerConfig().with_geometry((0.124,), "table") == ControllerConfig()
    r = run_trajectory(
        SimRig(twin_cfg),
        MocapFeedback(2),
        twin_calibration(twin_cfg),
        parse_trajectory("uni-high", 2),
        cfg,
        duration_s=20.0,
        rate_hz=85.0,
    )
    assert r.session.ended == "completed"
    assert len(r.segments) == 2 and len(r.theta_final) == 6
    for seg in r.segments:
        assert 0.1 < seg.rmse_tracking_truth_deg < 2.5  # the paper's uni-high: 4.09°
        assert seg.rmse_estimation_truth_deg < 1.5  # mocap's latency and hold
    assert r.saturated_fraction < 0.01
    lo, hi = cfg.theta_min * 2, cfg.theta_max * 2
    assert all(a <= x <= b for a, x, b in zip(lo, r.theta_min, hi, strict=True))
    assert all(a <= x <= b for a, x, b in zip(lo, r.theta_max, hi, strict=True))


def test_the_runner_refuses_a_rig_with_other_segments() -> None:
    cfg = ControllerConfig(lengths_m=(0.124, 0.124), warmup=False)
    with pytest.raises(ValueError, match="drives 4 compartments"):
        run_trajectory(
            SimRig(TwinConfig()),
            MocapFeedback(2),
            twin_calibration(),
            parse_trajectory("bi-low", 2),
            cfg,
            duration_s=1.0,
            rate_hz=85.0,
        )


def test_sim_control_cli(tmp_path: Path) -> None:
    """The installed command: two segments, s-bend, JSON per segment, the file written; a bad
    calibration count is one line and exit 1."""
    cal = tmp_path / "calibration.json"
    twin_calibration().save(cal)
    out = tmp_path / "run.mcap"
    proc = skinlearn(
        "sim",
        "control",
        "--calibration",
        cal,
        "--segments",
        "2",
        "--trajectory",
        "s-bend",
        "--duration",
        "6",
        "--no-plot",
        "--out",
        out,
        "--json",
    )
    assert proc.returncode == 0, proc.stderr
    doc = json.loads(proc.stdout)
    assert doc["n_segments"] == 2 and doc["ended"] == "completed" and out.exists()
    assert len(doc["segments"]) == 2 and len(doc["theta_final"]) == 6
    assert all(0 < s["rmse_tracking_truth_deg"] < 10 for s in doc["segments"])
    assert "segment 2: tracking / estimation RMSE (mocap)" in proc.stderr
    bad = skinlearn(
        "sim",
        "control",
        "--calibration",
        cal,
        "--calibration",
        cal,
        "--calibration",
        cal,
        "--segments",
        "2",
        "--duration",
        "1",
        "--out",
        tmp_path / "x.mcap",
    )
    assert bad.returncode == 2 and "one per segment (2); got 3" in bad.stderr  # a usage error


def test_the_rod_plant_takes_several_segments_and_the_flag(tmp_path: Path) -> None:
    """The rod plant chains n segments (tests/test_rod.py checks it); a rod config takes
    ``--segments`` like a PCC one, and a bad count is still refused naming the flag."""
    from skinlearn.sim.config import PlantConfig

    assert TwinConfig(segments=2, plant=PlantConfig(kind="rod")).compartments == (
        "A1", "B1", "A2", "B2",
    )  # fmt: skip
    rod = tmp_path / "rod.toml"
    rod.write_text('[plant]\nkind = "rod"\n')
    cal = tmp_path / "missing.json"
    flag = skinlearn("sim", "control", "--calibration", cal, "--config", rod, "--segments", "9")
    assert flag.returncode == 2 and "Traceback" not in flag.stderr, flag.stderr
    assert "'--segments'" in flag.stderr


@pytest.mark.slow
def test_demo_two_segment_section(tmp_path: Path) -> None:
    """The demo's two-segment section: every mounting × trajectory run, its row in the report
    with both segments' figures, and each segment's tracking PNG on disk."""
    from skinlearn.demo import MOUNTINGS, SEGMENT_RUNS, run_segments, segments_section

    runs = run_segments(tmp_path, twin_calibration(), 4.0, say=lambda m: None)
    assert set(runs) == {(m, n) for m in MOUNTINGS for n in SEGMENT_RUNS}
    text = "\n".join(segments_section(runs, 4.0))
    for (mounting, name), r in runs.items():
        s1, s2 = r.segments
        row = f"| {mounting} | {name} |"
        assert row in text and f"{s1.rmse_tracking_mocap_deg:.2f}°" in text
        assert math.isfinite(s2.rmse_tracking_mocap_deg)
        for seg in (1, 2):
            png = tmp_path / "runs" / f"n2-{mounting}-{name}-seg{seg}-tracking.png"
            assert png.read_bytes()[:4] == b"\x89PNG"

"""The MuJoCo rod plant (sim/rod.py) against closed forms, and the twin and pipeline on it."""

from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path

import mujoco
import numpy as np
import pytest
from installed_cli import emulated_rig, error_line, skinlearn
from stand_ins import twin_calibration

from skinlearn.config import ConfigError, from_dict
from skinlearn.demo import rod_snapshots
from skinlearn.kinematics import curvature_from_poses
from skinlearn.record.inspect import read_session
from skinlearn.sim.config import MocapConfig, PlantConfig, SkinBoardConfig, SkinConfig, TwinConfig
from skinlearn.sim.plot import plot_rod_shapes
from skinlearn.sim.rod import Obstacle, Rod, RodSegment, RodTwin
from skinlearn.sim.twin import make_twin

# Today's twin: L, m, K, D → EI = K L, ρA = m/L, τ_d = D/K.
L, M_KG, K, D = 0.124, 0.130, 1.05, 0.21
EI, RHO_A, TAU_D, G = K * L, M_KG / L, D / K, 9.81


def segment(**kw: object) -> RodSegment:
    args: dict = dict(
        length_m=L, mass_kg=M_KG, bending_stiffness_nm2=EI, retardation_s=TAU_D, elements=20
    )
    return RodSegment(**{**args, **kw})


def released(q0: np.ndarray, rod: Rod) -> Rod:
    rod.data.qpos[:] = q0
    mujoco.mj_forward(rod.model, rod.data)
    return rod


def bent_shape() -> np.ndarray:
    """Hinge angles of the rod at rest under a small tip force (close to the first mode)."""
    rod = Rod([segment()], 0.001, tip_load_n=(0.0, 0.05))
    rod.settle(3.0)
    return rod.data.qpos.copy()


# -- closed forms ------------------------------------------------------------------------------
def test_uniform_end_moment_gives_constant_curvature_m_over_ei() -> None:
    rod = Rod([segment()], 0.001)
    moment = 0.5
    rod.set_end_moment(moment)
    rod.settle(3.0)  # 15 τ_d
    assert rod.tip_angle == pytest.approx(moment * L / EI, rel=0.01)
    assert np.allclose(rod.curvature(), moment / EI, rtol=1e-4)


def test_chamber_moment_follows_its_width_profile_and_keeps_the_tip_angle() -> None:
    profile = (0.5, 1.0, 1.2, 1.0, 0.5)
    rod = Rod([segment(chamber_profile=profile)], 0.001, skins=[(0.0, L), (0.4 * L, 0.6 * L)])
    tau = 0.8
    rod.set_moments([tau])
    rod.settle(3.0)
    assert rod.tip_angle == pytest.approx(tau * L / EI, rel=1e-3)  # weights average to 1
    kappa = rod.curvature()
    expected = tau * segment(chamber_profile=profile).weights() / EI
    assert np.allclose(kappa, expected, rtol=1e-3)
    assert kappa[10] > 1.3 * kappa[0]  # wider in the middle: bends more there
    whole, middle = rod.skin_curvatures()
    assert whole == pytest.approx(rod.tip_angle / L, rel=1e-9)
    assert middle == pytest.approx(kappa[8:12].mean(), rel=1e-9)
    assert middle > 1.1 * whole


def test_horizontal_cantilever_sags_q_l4_over_8ei() -> None:
    rod = Rod([segment()], 0.001, gravity_m_s2=(0.0, -G, 0.0))
    rod.settle(3.0)
    _, y = rod.tip_position()
    expected = RHO_A * G * L**4 / (8 * EI)
    assert expected / L < 0.02  # small deflection
    assert -y == pytest.approx(expected, rel=0.02)


def test_gravity_hanging_stiffens_by_mgl_over_12_and_level_sags_wl3_over_6ei() -> None:
    """What the gravity section of the demo rests on. Hanging (gravity along the base
    tangent), a moment τ bends the rod to τ/(K + k_g), k_g = m g L/12 at small q (the arc
    centroid's x_c ≈ L(1/2 − q²/24)); level (gravity across it), the rod's own weight tilts
    the tip by w L³/(6 EI) (Euler–Bernoulli), what a PCC law without gravity must hold up."""
    hang = Rod([segment()], 0.002, gravity_m_s2=(G, 0.0, 0.0))
    hang.set_moments([0.02])
    level = Rod([segment()], 0.002, gravity_m_s2=(0.0, -G, 0.0))
    for rod in (hang, level):
        rod.settle(3.0)
    k_g = 0.02 / hang.tip_angle - K
    assert k_g == pytest.approx(M_KG * G * L / 12, rel=0.02)
    assert level.tip_angle == pytest.approx(-RHO_A * G * L**3 / (6 * EI), rel=0.01)


def test_tip_force_deflects_f_l3_over_3ei() -> None:
    force = 0.05
    rod = Rod([segment()], 0.001, tip_load_n=(0.0, force))
    rod.settle(3.0)
    assert rod.tip_position()[1] == pytest.approx(force * L**3 / (3 * EI), rel=0.01)


def test_first_free_vibration_frequency_is_euler_bernoulli() -> None:
    dt = 2e-5  # undamped: explicit stiffness needs ~1/ω_max of the 20-hinge chain
    rod = released(bent_shape(), Rod([segment(retardation_s=0.0)], dt, integrator="RK4"))
    every = 10
    y = np.empty(round(0.5 / (dt * every)))
    for i in range(y.size):
        rod.step(every)
        y[i] = rod.tip_position()[1]
    i = np.flatnonzero(np.diff(np.sign(y)) != 0)
    crossings = (i + y[i] / (y[i] - y[i + 1])) * dt * every
    omega = math.pi / np.mean(np.diff(crossings))
    assert crossings.size >= 10
    assert omega == pytest.approx(1.875**2 * math.sqrt(EI / (RHO_A * L**4)), rel=0.03)


def test_undamped_energy_is_conserved_over_a_second() -> None:
    dt = 2e-5
    rod = Rod([segment(retardation_s=0.0)], dt, gravity_m_s2=(0.0, -G, 0.0), integrator="RK4")
    rod = released(bent_shape(), rod)
    e0 = sum(rod.energy())
    energies = []
    for _ in range(100):
        rod.step(round(0.01 / dt))
        energies.append(sum(rod.energy()))
    kinetic, _ = rod.energy()
    assert max(abs(e - e0) for e in energies) < 0.01 * abs(e0)
    assert max(abs(e - energies[0]) for e in energies) > 0 or kinetic > 0  # it did move


@pytest.mark.parametrize("gravity", [0.0, G])
def test_damped_energy_never_rises(gravity: float) -> None:
    step = PlantConfig().step_s
    rod = Rod([segment()], step, gravity_m_s2=(0.0, -gravity, 0.0))
    rod = released(2 * bent_shape(), rod)
    energies = [sum(rod.energy())]
    for _ in range(round(1.0 / step)):
        rod.step()
        energies.append(sum(rod.energy()))
    rises = np.diff(energies)
    assert rises.max() <= 1e-12 * abs(energies[0])
    assert energies[-1] < energies[0] - 0.5 * abs(energies[0] - energies[-1]) + 1e-12


def test_friction_holds_inside_the_pcc_dead_band_and_slips_beyond() -> None:
    friction = 0.004
    rod = Rod([segment(friction_nm=friction)], 0.002)
    rod.set_moments([0.75 * friction])
    rod.settle(2.0)
    assert abs(rod.tip_angle) < 1e-9
    rod.set_moments([0.01])
    rod.settle(2.0)
    assert rod.tip_angle == pytest.approx((0.01 - friction) / K, rel=1e-3)
    rod.set_moments([0.0])
    rod.settle(2.0)  # springs back until K q is inside the band
    assert rod.tip_angle == pytest.approx(friction / K, rel=1e-3)


def test_the_obstacle_stops_the_rod_without_passing_through() -> None:
    thickness, post = 0.02, Obstacle(x_m=0.09, y_m=0.05, radius_m=0.01, friction=0.5)
    free = Rod([segment()], 0.002, thickness_m=thickness)
    blocked = Rod([segment()], 0.002, thickness_m=thickness, obstacle=post)
    for rod in (free, blocked):
        rod.set_moments([1.15])
        rod.settle(2.0)
    assert free.tip_angle == pytest.approx(1.15 / K, rel=1e-3)
    assert blocked.tip_angle < free.tip_angle - 0.15
    centre = np.array([post.x_m, post.y_m])
    gap = np.linalg.norm(blocked.shape() - centre, axis=1).min()
    assert gap > post.radius_m + 0.5 * thickness - 0.002  # MuJoCo's soft contact: ~mm


def test_segments_chain_each_with_its_own_chamber() -> None:
    first, second = segment(), segment(length_m=0.08, mass_kg=0.08, bending_stiffness_nm2=0.05)
    rod = Rod([first, second], 0.002)
    rod.set_moments([0.0, 0.02])
    rod.settle(3.0)
    q1, q2 = rod.segment_angles()
    assert abs(q1) < 1e-6
    assert q2 == pytest.approx(0.02 * 0.08 / 0.05, rel=1e-3)
    assert rod.tip_angle == pytest.approx(q1 + q2, abs=1e-12)
    rod.set_moments([0.0, 0.0])
    rod.set_end_moment(0.01)
    rod.settle(3.0)
    q1, q2 = rod.segment_angles()
    assert q1 == pytest.approx(0.01 * L / EI, rel=0.01)
    assert q2 == pytest.approx(0.01 * 0.08 / 0.05, rel=0.01)


def test_an_unstable_step_is_refused_with_the_numbers() -> None:
    with pytest.raises(ValueError, match=r"retardation time 0\.0002 s"):
        Rod([segment(retardation_s=0.0002)], 0.001)


# -- the twin on the rod -----------------------------------------------------------------------
def rod_twin(**plant: object) -> RodTwin:
    twin = make_twin(TwinConfig(plant=PlantConfig(kind="rod", **plant)))  # type: ignore[arg-type]
    assert isinstance(twin, RodTwin)
    return twin


def test_rod_twin_matches_the_pcc_twin_at_full_duty_and_in_time() -> None:
    rod, pcc = rod_twin(), make_twin(TwinConfig())
    for twin in (rod, pcc):
        twin.set_duty(1.0, 0.0)
        twin.advance(3_000_000_000)
    assert math.degrees(rod.q) == pytest.approx(62.0, abs=1.5)
    assert math.degrees(rod.q) == pytest.approx(math.degrees(pcc.q), abs=0.5)
    for twin in (rod, pcc):
        twin.set_duty(0.0, 1.0)
        twin.advance(6_000_000_000)
    assert math.degrees(rod.q) == pytest.approx(-54.0, abs=1.5)
    # Slow time constant: a torque step, time to 63 %.
    times = []
    for twin in (rod_twin(), make_twin(TwinConfig())):
        twin.set_torque(0.5)
        t = 0
        while twin.q < (1 - math.exp(-1)) * 0.5 / K:
            t += 2_000_000
            twin.advance(t)
        times.append(t * 1e-9)
    assert times[0] == pytest.approx(D / K, rel=0.03)
    assert times[0] == pytest.approx(times[1], rel=0.03)


def test_rod_twin_mocap_reads_the_tip_angle_and_position() -> None:
    twin = rod_twin()
    twin.set_duty(0.8, 0.0)
    twin.advance(2_000_000_000)
    frame = twin.mocap_out[-1]
    base, tip = frame.bodies
    q = curvature_from_poses(base.orientation, tip.orientation, twin.normal_in_base)
    assert q == pytest.approx(twin.q, abs=math.radians(0.5))
    assert math.dist(tip.position_m, base.position_m) == pytest.approx(
        math.hypot(*twin.rod.tip_position()), abs=0.001
    )


def test_rod_skins_read_the_strain_under_their_footprint() -> None:
    # A skin over the middle third reads more than one over the whole length (the chamber is
    # widest in the middle), while the tip angle is unchanged.
    whole = rod_twin(skin_a_span=(0.0, 1.0))
    middle = rod_twin(skin_a_span=(1 / 3, 2 / 3))
    for twin in (whole, middle):
        twin.set_torque(0.6)
        twin.advance(3_000_000_000)
    assert whole.q == pytest.approx(middle.q, rel=1e-9)
    assert whole._sensed[1] == pytest.approx(whole.q, rel=1e-6)
    assert middle._sensed[1] > 1.1 * whole.q
    assert middle.skin_out[-1].adc[0] > whole.skin_out[-1].adc[0] + 5


def test_hanging_mount_points_gravity_down_the_rod() -> None:
    hanging = MocapConfig(mount_yaw_rad=-math.pi / 2, mount_tilt_rad=math.pi / 2)
    hang = make_twin(TwinConfig(plant=PlantConfig(kind="rod"), mocap=hanging))
    assert isinstance(hang, RodTwin)
    assert np.allclose(hang.rod.model.opt.gravity, (G, 0.0, 0.0), atol=1e-9)
    table = rod_twin()
    assert table.rod.model.opt.gravity[2] == pytest.approx(-G, rel=1e-3)  # presses the table
    # Hanging, the chamber bends it less than on the table: gravity pulls it straight.
    for twin in (hang, table):
        twin.set_duty(1.0, 0.0)
        twin.advance(3_000_000_000)
    assert hang.q < table.q - math.radians(0.3)


def test_plant_config_refuses_bad_values_naming_them() -> None:
    for data, needle in [
        ({"kind": "beam"}, "plant.kind"),
        ({"chamber_profile": [1.0, float("nan")]}, "chamber_profile"),
        ({"skin_a_span": [0.9, 0.1]}, "skin_a_span"),
        ({"elements": 5}, "elements"),
        ({"tip_load_n": [0.0, float("inf")]}, "tip_load_n"),
        ({"step_s": 0.0}, "step_s"),
    ]:
        with pytest.raises(ConfigError, match=needle):
            from_dict(TwinConfig, {"plant": data})
    unstable = {"plant": {"kind": "rod", "step_s": 0.01}, "segment": {"damping_nms_per_rad": 0.001}}
    with pytest.raises(ConfigError, match=r"plant\.step_s 0\.01 s must be below"):
        from_dict(TwinConfig, unstable)
    assert dataclasses.replace(TwinConfig()).plant.kind == "pcc"


def write_rod_rig(tmp_path: Path, extra: str = "") -> Path:
    rig = tmp_path / "rod.toml"
    rig.write_text(f'kind = "sim"\n\n[twin.plant]\nkind = "rod"\n{extra}')
    return rig


def test_record_on_the_rod_twin_writes_a_valid_session(tmp_path: Path) -> None:
    out = tmp_path / "rod.mcap"
    res = skinlearn(
        "record", "--rig", write_rod_rig(tmp_path), "--pattern", "bi", "--duration", "6",
        "--no-warmup", "--out", out, cwd=tmp_path,
    )  # fmt: skip
    assert res.returncode == 0, res.stderr
    src = read_session(out)
    assert src.complete
    summary = src.summary()
    assert summary["ended"] == "completed", summary
    mocap = [m["curvature_rad"] for _, _, m in src.decoded("/curvature") if m["valid"]]
    truth = [m["curvature_rad"] for _, _, m in src.decoded("/twin/truth")]
    assert len(mocap) > 600 and len(truth) > 300
    assert max(abs(c) for c in mocap) > math.radians(5)
    assert max(abs(c) for c in mocap) == pytest.approx(max(abs(c) for c in truth), abs=0.02)


def test_record_refuses_a_bad_rod_config_in_one_line(tmp_path: Path) -> None:
    rig = write_rod_rig(tmp_path, "chamber_profile = [0.0, 0.0]\n")
    line = error_line(skinlearn("record", "--rig", rig, "--duration", "1", cwd=tmp_path))
    assert "chamber_profile" in line and "rod.toml" in line


def test_the_rod_is_not_an_arc_and_the_figure_shows_it(tmp_path: Path) -> None:
    shots = rod_snapshots(TwinConfig(plant=PlantConfig(kind="rod")), (1.5,))
    ((_, pts),) = shots
    seg = np.diff(pts, axis=0)
    s = np.concatenate([[0.0], np.cumsum(np.hypot(seg[:, 0], seg[:, 1]))])
    q = math.atan2(seg[-1, 1], seg[-1, 0])
    assert math.degrees(q) == pytest.approx(62.4, abs=1.0)
    arc = np.column_stack([np.sin(q * s / L), 1 - np.cos(q * s / L)]) * (L / q)
    gap = np.hypot(*(pts - arc).T).max()
    assert 0.001 < gap < 0.01  # 1–10 mm off the arc of the same tip angle
    png = plot_rod_shapes(shots, tmp_path / "shape.png")
    assert png.read_bytes()[:4] == b"\x89PNG"


def test_demo_refuses_an_unknown_plant_in_one_line(tmp_path: Path) -> None:
    line = error_line(skinlearn("demo", "--plant", "beam", "--out", tmp_path / "d", cwd=tmp_path))
    assert "--plant" in line and "beam" in line


def test_rod_twin_feeds_extra_skins_the_tip_angle() -> None:
    cfg = TwinConfig(
        plant=PlantConfig(kind="rod"),
        extra_skins=(SkinConfig(),),
        skin_board=SkinBoardConfig(channels=("A", "B", "C")),
    )
    twin = make_twin(cfg)
    twin.set_duty(0.8, 0.0)
    twin.advance(2_000_000_000)
    frame = twin.skin_out[-1]
    assert len(frame.adc) == 3
    assert frame.adc[2] > frame.adc[1]  # C sits over A (its default), stretched by q > 0


# -- several segments --------------------------------------------------------------------------
def test_two_segments_with_equal_moments_bend_as_one_long_rod_on_the_arc() -> None:
    """Two segments of length L, each under the same uniform moment M, are one rod of length
    2L under M: constant curvature κ = M/EI, each segment's angle M·L/EI, ring 1 and the tip
    on the circle of radius 1/κ, (sin κs, 1 − cos κs)/κ at s = L and 2L."""
    moment = 0.05
    two = Rod([segment(), segment()], 0.002)
    two.set_moments([moment, moment])
    one = Rod([segment(length_m=2 * L, mass_kg=2 * M_KG, elements=40)], 0.002)
    one.set_moments([moment])
    for rod in (two, one):
        rod.settle(3.0)
    kappa = moment / EI
    q1, q2 = two.segment_angles()
    assert q1 == pytest.approx(kappa * L, rel=1e-4)
    assert q2 == pytest.approx(kappa * L, rel=1e-4)
    assert two.tip_angle == pytest.approx(one.tip_angle, rel=1e-6)
    assert np.allclose(two.curvature(), kappa, rtol=1e-4)
    on_arc = [(math.sin(kappa * s) / kappa, (1 - math.cos(kappa * s)) / kappa) for s in (L, 2 * L)]
    rings = two.ring_positions()
    assert np.allclose(rings, on_arc, atol=5e-5), (rings, on_arc)  # 0.05 mm: the chain's chords
    assert np.allclose(rings[1], one.tip_position(), atol=1e-9)


def test_two_segment_rod_twin_each_segment_its_chambers_skins_and_rings() -> None:
    """A 2-segment rod twin: segment 2's compartment bends segment 2 only; the skins over it
    read it; motion capture on every ring gives each segment's angle and the rings where the
    rod's segment ends are."""
    cfg = TwinConfig(plant=PlantConfig(kind="rod"), segments=2)
    twin = make_twin(cfg)
    assert isinstance(twin, RodTwin)
    twin.set_duty(0.0, 0.0, 1.0, 0.0)
    twin.advance(3_000_000_000)
    q1, q2 = twin.q_seg
    assert abs(q1) < math.radians(0.3)  # the dead band of the ball transfers
    assert math.degrees(q2) == pytest.approx(62.0, abs=1.5)  # the single segment's full-A bend
    assert twin.state.q_seg == pytest.approx((q1, q2))
    frame = twin.mocap_out[-1]
    assert [b.name for b in frame.bodies] == ["base", "ring1", "tip"]
    base, ring, tip = frame.bodies
    normal = twin.normal_in_base
    assert curvature_from_poses(base.orientation, ring.orientation, normal) == pytest.approx(
        q1, abs=math.radians(0.5)
    )
    assert curvature_from_poses(ring.orientation, tip.orientation, normal) == pytest.approx(
        q2, abs=math.radians(0.5)
    )
    r1, r2 = twin.rod.ring_positions()
    assert math.dist(ring.position_m, base.position_m) == pytest.approx(math.hypot(*r1), abs=1e-3)
    assert math.dist(tip.position_m, base.position_m) == pytest.approx(math.hypot(*r2), abs=1e-3)
    # The skins: A1, B1, A2, B2 on the board; A2 over the filled chamber reads its bend.
    adc = dict(zip(cfg.skin_board.channels, twin.skin_out[-1].adc, strict=True))
    assert set(adc) == {"A1", "B1", "A2", "B2"}
    rest = make_twin(cfg)
    rest.advance(3_000_000_000)
    rest_adc = dict(zip(cfg.skin_board.channels, rest.skin_out[-1].adc, strict=True))
    assert adc["A2"] > rest_adc["A2"] + 50
    assert abs(adc["A1"] - rest_adc["A1"]) < 0.2 * (adc["A2"] - rest_adc["A2"])


def test_sim_control_closes_the_loop_on_a_two_segment_rod(tmp_path: Path) -> None:
    """The installed command on a 2-segment rod, hanging, loop closed on every ring's motion
    capture with gravity in the law: both segments track, the file holds both segments."""
    cfg = tmp_path / "rod2.toml"
    cfg.write_text('segments = 2\nmounting = "hanging"\n\n[plant]\nkind = "rod"\n')
    cal = tmp_path / "calibration.json"
    twin_calibration().save(cal)
    out = tmp_path / "run.mcap"
    proc = skinlearn(
        "sim", "control", "--calibration", cal, "--config", cfg, "--trajectory", "s-bend",
        "--duration", "6", "--no-plot", "--out", out, "--json",
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    doc = json.loads(proc.stdout)
    assert doc["n_segments"] == 2 and doc["ended"] == "completed"
    assert all(0 < s["rmse_tracking_mocap_deg"] < 10 for s in doc["segments"]), doc["segments"]
    src = read_session(out)
    truth = [m["curvatures_rad"] for _, _, m in src.decoded("/twin/truth")]
    assert len(truth) > 100 and all(len(q) == 2 for q in truth)
    assert min(q[0] for q in truth) < -math.radians(5) < math.radians(5) < max(q[1] for q in truth)


def test_rig_emulate_and_doctor_on_the_rod_plant(tmp_path: Path) -> None:
    """``rig emulate --config`` with a rod twin behind the emulated boards and NatNet, then
    ``doctor`` against it, both the installed command. A 1 N tip load bends the vented rod to
    F·L²/(2·EI) = 3.4° less the ball transfers' dead band (a PCC twin would read 0°): doctor's
    curvature line shows the rod is what answers."""
    twin = tmp_path / "twin.toml"
    twin.write_text('[plant]\nkind = "rod"\ntip_load_n = [0.0, 1.0]\n')
    with emulated_rig(tmp_path, "--config", twin, "--duration", "120") as rig:
        res = skinlearn("doctor", "--rig", rig)
        assert res.returncode == 0, res.stdout + res.stderr
        assert "the rig is ready" in res.stdout
        line = next(x for x in res.stdout.splitlines() if "° now" in x)
        q_deg = float(line.split("° now")[0].split()[-1])
        bend = math.degrees(1.0 * L**2 / (2 * EI))
        dead_band = math.degrees(0.004 / K)  # friction F holds it short by up to F/K
        assert bend - dead_band - 0.2 <= q_deg <= bend + 0.1, line  # measured in-process 3.14°


def test_demo_gravity_section_reports_each_run_and_the_measured_sag() -> None:
    """The report's rod-under-gravity section: one row per mounting × trajectory × law with
    that run's figures, and the vented rod's sag measured on the rod at each mounting (0 hanging,
    −w L³/(6 EI) level)."""
    from skinlearn.control.runner import RunResult
    from skinlearn.demo import GRAVITY_LAWS, gravity_section
    from skinlearn.record.session import SessionStats

    runs = {}
    for i, (where, name, law) in enumerate(
        (w, n, law)
        for w in ("hanging", "tilt 90°")
        for n in ("uni-low", "bi-high")
        for law in GRAVITY_LAWS
    ):
        runs[where, name, law] = RunResult(
            SessionStats(),
            rmse_tracking_mocap_deg=1.0 + i / 100,
            rmse_estimation_mocap_deg=0.5,
            theta_min=(0.001, 0.1, 0.1),
            theta_max=(0.01, 1.0 + i / 100, 0.3),
        )
    text = "\n".join(gravity_section(runs, 120.0))
    rows = [line for line in text.splitlines() if line.startswith("| hanging") or "| tilt" in line]
    assert len(rows) == 8
    assert "| tilt 90° | bi-high | 5.1° / 3.73° | PCC + gravity | 1.07° |" in text
    level = math.degrees(RHO_A * G * L**3 / (6 * EI))
    assert f"-{level:.2f}° tilt 90°" in text and " 0.00° hanging" in text

"""calibrate-pwm off a table (calibrate/gravity.py): the gravity parameters β = m·g·L that the
vented segments' statics identify, gravity taken out of the levels and the torque step, the
calibration file's ``gravity``, and Θ̂(0) from it."""

from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path

import numpy as np
import pytest
from installed_cli import skinlearn
from scipy.optimize import brentq
from stand_ins import twin_calibration

from skinlearn.calibrate.gravity import identify
from skinlearn.calibrate.pwm_map import Calibration, GravityFit
from skinlearn.config import ConfigError
from skinlearn.control.config import ControllerConfig
from skinlearn.control.runner import initial_theta
from skinlearn.sim.chain import STANDARD_GRAVITY, Chain, gravity_in_base
from skinlearn.sim.config import TwinConfig

SEG = TwinConfig().segment
BETA = SEG.mass_kg * STANDARD_GRAVITY * SEG.length_m  # the twin's m·g·L, 0.158 Nm


def test_vented_segment_statics_identify_the_distal_weight_exactly() -> None:
    """Closed form: segment 1 held at q₁, segment 2 vented settles where
    K q₂ + Γ₂₂(q)β₂ = 0; from those states the fit returns β₂ (and leaves β₁, which no
    vented row sees in segment 1's session, unidentified)."""
    chain = Chain((0.124, 0.124), gravity_in_base("hanging"))
    k, beta = 1.0, (0.2, 0.15)
    states = []
    for q1 in np.linspace(-1.2, 1.2, 9):

        def row2(q2: float, q1: float = float(q1)) -> float:
            gam = chain.gravity_regressor([q1, q2])[1]
            return k * q2 + sum(g * b for g, b in zip(gam, beta, strict=True))

        states.append([float(q1), brentq(row2, -1.0, 1.0, xtol=1e-15)])
    assert max(abs(q[1]) for q in states) > math.radians(1)  # gravity bends the vented one
    est, std = identify(chain, 0, states, k)
    assert math.isnan(est[0]) and math.isnan(std[0])
    assert est[1] == pytest.approx(beta[1], rel=1e-9)
    est, _ = identify(Chain((0.124,), gravity_in_base("hanging")), 0, [[0.5]], k)
    assert math.isnan(est[0])  # one segment: no vented row


def test_calibration_json_keeps_gravity_and_refuses_a_bad_value(tmp_path: Path) -> None:
    cal = dataclasses.replace(
        twin_calibration(), gravity=GravityFit("hanging", 0.0, (math.nan, 0.15), (math.nan, 1e-3))
    )
    path = cal.save(tmp_path / "cal.json")
    back = Calibration.load(path)
    assert back.gravity is not None and back.gravity.mgl_nm[1] == 0.15
    assert math.isnan(back.gravity.mgl_nm[0])
    data = json.loads(path.read_text())
    assert data["gravity"]["mgl_nm"] == [None, 0.15]
    data["gravity"]["mgl_nm"][1] = -1.0
    path.write_text(json.dumps(data))
    with pytest.raises(ConfigError, match=r"cal\.json: gravity\.mgl_nm\[1\] must be within"):
        Calibration.load(path)


def test_theta0_mass_starts_from_the_identified_gravity_parameter() -> None:
    """Off a table each segment's m·L² in Θ̂(0) is β·L/|g| where a calibration holds β, the
    nominal elsewhere; on a table the calibration's gravity is not used."""
    cal = dataclasses.replace(
        twin_calibration(), gravity=GravityFit("hanging", 0.0, (math.nan, BETA), (math.nan, 0.0))
    )
    cfg = ControllerConfig().with_geometry((SEG.length_m,) * 2, "hanging")
    theta = initial_theta(cfg, [cal, cal])
    assert theta[0] == cfg.theta0[0]
    assert theta[3] == pytest.approx(SEG.mass_kg * SEG.length_m**2, rel=1e-12)
    assert theta[1:3] == theta[4:6] == cfg.theta0[1:]
    table = ControllerConfig().with_geometry((SEG.length_m,) * 2, "table")
    assert initial_theta(table, [cal, cal]) == tuple(table.theta0) * 2


def test_calibrate_pwm_on_one_hanging_segment(tmp_path: Path) -> None:
    """The installed command on a hanging 1-segment twin: exit 0; the file's gravity names
    the mounting and leaves β unidentified (a segment's weight on itself is a stiffness β/12
    that no steady state separates from K); K against the twin's true torque is K + β/12."""
    rig = tmp_path / "h1.toml"
    rig.write_text('kind = "sim"\n\n[twin]\nmounting = "hanging"\n')
    cal = tmp_path / "cal.json"
    p = skinlearn("calibrate-pwm", "--rig", rig, "--out", tmp_path / "h.mcap",
                  "--calibration", cal, "--no-plot", "--json")  # fmt: skip
    assert p.returncode == 0, p.stderr
    data = json.loads(cal.read_text())
    assert data["gravity"] == {"mgl_nm": [None], "mgl_std_nm": [None], "mounting": "hanging",
                               "tilt_rad": 0.0}  # fmt: skip
    out = json.loads(p.stdout[p.stdout.index("{") :])
    for step in out["step_fits"].values():
        k_eff = SEG.stiffness_nm_per_rad + BETA / 12
        assert step["K_true_torque"] == pytest.approx(k_eff, rel=0.02)
        assert step["D_true_torque"] == pytest.approx(SEG.damping_nms_per_rad, rel=0.10)


@pytest.mark.slow
def test_calibrate_pwm_on_two_hanging_segments_identifies_the_distal_weight(
    tmp_path: Path,
) -> None:
    """Two hanging segments: each session's vented segment gives segment 2's β = m·g·L
    within 10 % of the twin's (in the calibration's torque units, K_nom/K = 1/1.05 of it),
    and with gravity taken out each segment's K against the true torque is the twin's K
    within 3 % (without: segment 1 read K + ~β₂ = 1.21, +15 %); ``--from`` refits the same."""
    rig = tmp_path / "h2.toml"
    rig.write_text('kind = "sim"\n\n[twin]\nsegments = 2\nmounting = "hanging"\n')
    p = skinlearn("calibrate-pwm", "--rig", rig, "--out", tmp_path / "h.mcap",
                  "--calibration", tmp_path / "cal.json", "--no-plot", "--json")  # fmt: skip
    assert p.returncode == 0, p.stderr
    out = json.loads(p.stdout[p.stdout.index('{"segments"') :])
    for i, seg in enumerate(out["segments"], start=1):
        grav = seg["calibration"]["gravity"]
        assert grav["mounting"] == "hanging" and grav["mgl_nm"][0] is None
        assert grav["mgl_nm"][1] == pytest.approx(BETA, rel=0.10)
        for step in seg["step_fits"].values():
            assert step["K_true_torque"] == pytest.approx(SEG.stiffness_nm_per_rad, rel=0.03)
        assert Calibration.load(tmp_path / f"cal-seg{i}.json").gravity is not None
    again = tmp_path / "again.json"
    p = skinlearn("calibrate-pwm", "--from", tmp_path / "h-seg1.mcap", "--calibration", again,
                  "--no-plot")  # fmt: skip
    assert p.returncode == 0, p.stderr
    first = json.loads((tmp_path / "cal-seg1.json").read_text())
    assert json.loads(again.read_text())["gravity"] == first["gravity"]

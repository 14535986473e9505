"""A deploy bundle of an n-segment model holds every segment's calibration, and ``run`` drives
each segment through its own: deploy → bundle → runner, in-process and through the installed
commands."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest
from installed_cli import error_line, skinlearn
from stand_ins import twin_calibration

from skinlearn.calibrate.pwm_map import Calibration
from skinlearn.control.bundle import BundleError, calibration_file, load_bundle
from skinlearn.control.config import ControllerConfig
from skinlearn.control.runner import ControlPolicy
from skinlearn.control.trajectory import PRESETS, on_every_segment, tabulate
from skinlearn.data.build import BuildSettings, build_dataset
from skinlearn.deploy.export import DeployError, deploy
from skinlearn.record.inspect import read_session
from skinlearn.record.patterns import PatternConfig, generate_segments
from skinlearn.record.session import SessionConfig, record
from skinlearn.rig.sim import SimRig
from skinlearn.sim.config import TwinConfig
from skinlearn.train.config import TrainConfig
from skinlearn.train.sweep import fit


@pytest.fixture(scope="module")
def two_output_model(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A (barely trained) 2-output model on two short 2-segment twin sessions."""
    root = tmp_path_factory.mktemp("bundle2")
    paths = []
    for i in range(2):
        rig = SimRig(TwinConfig(seed=60 + i, segments=2))
        pattern = PatternConfig(kind="bi", duration_s=8.0, seed=60 + i, warmup=False)
        path = root / f"s{i}.mcap"
        record(rig, generate_segments(pattern, 2), path, SessionConfig(rate_hz=60.0))
        paths.append(path)
    build_dataset(paths, root / "data", BuildSettings(test=("s1",)), on_warning=lambda w: None)
    cfg = TrainConfig(hidden=8, window=64, batch=6, max_epochs=2, val_every=1, patience=50)
    fit(root / "data", root / "model", cfg, baselines=False)
    return root / "model"


@pytest.fixture(scope="module")
def two_calibrations(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    """Two different calibrations: segment 2's torques in other nominal units (K_nom 1.6) and
    with a lower duty ceiling, so its map, range and ceiling all differ from segment 1's."""
    root = tmp_path_factory.mktemp("cals")
    first = twin_calibration().save(root / "cal-seg1.json")
    second = dataclasses.replace(twin_calibration(k_nominal=1.6), max_duty=0.8)
    return first, second.save(root / "cal-seg2.json")


def test_deploy_bundles_each_segments_calibration_and_the_runner_uses_it(
    two_output_model: Path, two_calibrations: tuple[Path, Path], tmp_path: Path
) -> None:
    first, second = two_calibrations
    rep = deploy(two_output_model, [first, second], tmp_path / "b")
    assert rep.outputs == 2 and rep.calibrations == ("calibration.json", "calibration-2.json")
    for i, src in enumerate((first, second), start=1):
        assert (tmp_path / "b" / calibration_file(i)).read_text() == src.read_text()
    b = load_bundle(tmp_path / "b")
    given = [Calibration.load(first), Calibration.load(second)]
    assert [c.to_json() for c in b.calibrations] == [c.to_json() for c in given]

    cfg = ControllerConfig().with_geometry((0.124, 0.124), "table", 0.0)
    reference = tabulate(on_every_segment(PRESETS["uni-low"], 2), 85.0, 2.0, 1.5)
    policy = ControlPolicy(b.estimator, b.calibrations, cfg, reference, 85.0)
    ranges = [c.torque_range_nm for c in given]
    assert ranges[0] != ranges[1]
    for seg, cal in enumerate(given):
        assert policy.calibrations[seg].to_json() == cal.to_json()
        for torque in np.linspace(ranges[seg][0], ranges[seg][1], 9):
            duty, sat = policy.duty_for_torque[seg](float(torque))
            want, want_sat = cal.duty_for_torque(float(torque))
            assert duty == pytest.approx(want, abs=1e-9) and sat == want_sat
    # segment 2's own ceiling (0.8) caps its duties, not segment 1's (1.0)
    assert policy.duty_for_torque[1](ranges[1][1])[0][0] <= 0.8
    assert policy.duty_for_torque[0](ranges[0][1])[0][0] > 0.8


def test_a_bundle_with_the_wrong_number_of_calibrations_is_refused(
    two_output_model: Path, two_calibrations: tuple[Path, Path], tmp_path: Path
) -> None:
    first, second = two_calibrations
    with pytest.raises(DeployError, match="3 files for a model of 2 segments"):
        deploy(two_output_model, [first, second, first], tmp_path / "x")
    deploy(two_output_model, [first], tmp_path / "one")  # one for every segment
    assert len(load_bundle(tmp_path / "one").calibrations) == 1
    (tmp_path / "one" / "calibration-2.json").write_text(second.read_text())
    (tmp_path / "one" / "calibration-3.json").write_text(second.read_text())
    with pytest.raises(BundleError, match="3 calibrations for a model of 2 segment"):
        load_bundle(tmp_path / "one")


def test_cli_deploy_and_run_with_a_calibration_per_segment(
    two_output_model: Path, two_calibrations: tuple[Path, Path], tmp_path: Path
) -> None:
    """The installed commands: ``deploy --calibration`` once per segment, then ``run`` on a
    2-segment twin: the session file carries each segment's calibration as given."""
    first, second = two_calibrations
    bundle = tmp_path / "b"
    p = skinlearn("deploy", two_output_model, "--calibration", first, "--calibration", second,
                  "--out", bundle)  # fmt: skip
    assert p.returncode == 0, p.stderr
    assert "calibration-2.json" in p.stdout
    rig = tmp_path / "twin2.toml"
    rig.write_text('kind = "sim"\n\n[twin]\nsegments = 2\n')
    out = tmp_path / "run.mcap"
    p = skinlearn("run", bundle, "--rig", rig, "--trajectory", "s-bend", "--duration", "2",
                  "--no-warmup", "--out", out, "--no-plot", "--json")  # fmt: skip
    assert p.returncode == 0, p.stderr
    attached = {a.name: a.data.decode() for a in read_session(out).attachments}
    for name, src in (("calibration.json", first), ("calibration-2.json", second)):
        assert json.loads(attached[name]) == json.loads(src.read_text())
    p = skinlearn("deploy", two_output_model, "--calibration", first, "--calibration", first,
                  "--calibration", second, "--out", tmp_path / "x")  # fmt: skip
    line = error_line(p)
    assert "--calibration" in line and "3 files" in line

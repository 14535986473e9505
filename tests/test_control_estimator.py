"""The onnxruntime estimator against torch, its contract checks, and bundle loading."""

from __future__ import annotations

import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from test_control_fixtures import export_lstm, make_bundle

from skinlearn.control.bundle import BundleError, load_bundle
from skinlearn.control.config import ControllerConfig
from skinlearn.control.estimator import (
    EstimatorError,
    NonFiniteEstimate,
    OnnxEstimator,
)
from skinlearn.record.contract import ContractError, feature_sources


def test_onnx_steps_match_torch_eager_with_carried_state(tmp_path: Path) -> None:
    path = tmp_path / "model.onnx"
    model = export_lstm(path, ("pwm_a", "pwm_b", "skin_a", "skin_b"), hidden=12, scale=1.0)
    est = OnnxEstimator(path)
    assert est.features == ("pwm_a", "pwm_b", "skin_a", "skin_b")
    assert (est.rate_hz, est.hidden_size) == (85.0, 12)
    rng = np.random.default_rng(0)
    xs = np.column_stack([rng.uniform(0, 1, (300, 2)), rng.uniform(300, 700, (300, 2))])
    h = torch.zeros(1, 1, 12)
    c = torch.zeros(1, 1, 12)
    ours, theirs = [], []
    with torch.no_grad():
        for x in xs:
            y, h, c = model(torch.tensor(x, dtype=torch.float32)[None], h, c)
            theirs.append(float(y[0, 0]))
            ours.append(est.step(x))
    np.testing.assert_allclose(ours, theirs, atol=2e-6)
    # the state matters: a reset gives the first output again, not the 300th
    assert abs(ours[-1] - ours[0]) > 1e-4
    est.reset()
    assert est.step(xs[0]) == pytest.approx(ours[0], abs=1e-7)
    # a pre-warm runs the model but leaves the state alone: the steps after it are unchanged
    est.reset()
    for i, x in enumerate(xs[:50]):
        est.prewarm()
        assert est.step(x) == ours[i]


def test_non_finite_output_is_flagged_or_raised(tmp_path: Path) -> None:
    path = tmp_path / "nan.onnx"
    export_lstm(path, nan_output=True)
    est = OnnxEstimator(path)
    assert math.isnan(est.step([0.5, 500.0])) and not est.last_finite
    strict = OnnxEstimator(path, strict=True)
    with pytest.raises(NonFiniteEstimate, match="estimate nan"):
        strict.step([0.5, 500.0])


def test_contract_violations_are_named(tmp_path: Path) -> None:
    import onnx

    with pytest.raises(EstimatorError, match="no such file"):
        OnnxEstimator(tmp_path / "missing.onnx")
    (tmp_path / "junk.onnx").write_bytes(b"not a model")
    with pytest.raises(EstimatorError, match="not a loadable ONNX model"):
        OnnxEstimator(tmp_path / "junk.onnx")
    path = tmp_path / "m.onnx"
    export_lstm(path)
    m = onnx.load(str(path))
    del m.metadata_props[:]
    onnx.save(m, str(tmp_path / "nometa.onnx"))
    with pytest.raises(EstimatorError, match="metadata_props lack 'features'"):
        OnnxEstimator(tmp_path / "nometa.onnx")
    m = onnx.load(str(path))
    for p in m.metadata_props:
        if p.key == "hidden_size":
            p.value = "9"
    onnx.save(m, str(tmp_path / "badh.onnx"))
    with pytest.raises(
        EstimatorError, match=r"input 'h' has shape \[1, 1, 8\], expected \[1, 1, 9\]"
    ):
        OnnxEstimator(tmp_path / "badh.onnx")


def test_feature_sources() -> None:
    src = feature_sources(["pwm_a", "pwm_b", "skin_a", "skin_b"], ("A", "B"), ("B", "A"))
    assert src == [("pwm", 0), ("pwm", 1), ("skin", 1), ("skin", 0)]
    with pytest.raises(ContractError, match="feature 'skin_c' is not one this rig provides"):
        feature_sources(["skin_c"], ("A", "B"), ("A", "B"))


def test_bundle_loads_and_names_bad_files(tmp_path: Path) -> None:
    folder = make_bundle(tmp_path / "b")
    b = load_bundle(folder)
    assert b.rate_hz == 85.0 and b.features == ("pwm_a", "skin_a")
    assert b.controller == ControllerConfig()
    assert set(b.calibration.compartments) == {"A", "B"}

    with pytest.raises(BundleError, match="not a bundle folder"):
        load_bundle(tmp_path / "nothing")
    (folder / "calibration.json").rename(tmp_path / "cal.json")
    with pytest.raises(BundleError, match=r"missing calibration\.json"):
        load_bundle(folder)
    (tmp_path / "cal.json").rename(folder / "calibration.json")

    (folder / "controller.toml").write_text("kd = 0.5\nlamda_per_s = 2\n")
    with pytest.raises(BundleError, match=r"controller\.toml: unknown key 'lamda_per_s'"):
        load_bundle(folder)
    (folder / "controller.toml").write_text("rate_hz = 60.0\n")
    with pytest.raises(BundleError, match="rate_hz = 60 differs from the model's 85 Hz"):
        load_bundle(folder)
    (folder / "controller.toml").write_text("theta0 = [0.6, 0.1, 0.1]\ntheta_max = [0.5, 5, 1]\n")
    with pytest.raises(BundleError, match=r"theta0 .* lies outside the projection bounds"):
        load_bundle(folder)
    (folder / "controller.toml").write_text("kd = 0.5\n")
    assert load_bundle(folder).controller.kd == 0.5

    (folder / "calibration.json").write_text("{}")
    with pytest.raises(BundleError, match=r"calibration\.json: not a skinlearn calibration"):
        load_bundle(folder)


def test_controller_config_round_trips_through_toml(tmp_path: Path) -> None:
    cfg = ControllerConfig(sigma=0.1, dead_zone_rad_s=0.02, rate_hz=60.0)
    assert ControllerConfig.load(cfg.save(tmp_path / "c.toml")) == cfg
    paper = ControllerConfig.paper()
    assert ControllerConfig.load(paper.save(tmp_path / "p.toml")) == paper


def test_runner_imports_without_torch() -> None:
    code = (
        "import sys\n"
        "import skinlearn.control.runner, skinlearn.control.bundle, skinlearn.record.session\n"
        "import skinlearn.control.estimator, skinlearn.control.plot\n"
        "assert 'torch' not in sys.modules, 'torch was imported'\n"
        "import skinlearn.cli.run\n"
        "assert 'torch' not in sys.modules, 'torch was imported by the CLI command'\n"
    )
    subprocess.run([sys.executable, "-c", code], check=True)


def test_runner_works_with_torch_unimportable(tmp_path: Path) -> None:
    """Run the estimator and a session with torch made unimportable, as on a lab PC."""
    folder = make_bundle(tmp_path / "b")
    code = (
        "import sys\n"
        "sys.modules['torch'] = None  # any 'import torch' now raises ImportError\n"
        "from skinlearn.control.bundle import load_bundle\n"
        "from skinlearn.control.runner import run_trajectory\n"
        "from skinlearn.control.trajectory import PRESETS\n"
        "from skinlearn.rig.sim import SimRig\n"
        f"b = load_bundle({str(folder)!r})\n"
        "cfg = b.controller.__class__(warmup=False)\n"
        "r = run_trajectory(SimRig(), b.estimator, b.calibration, PRESETS['uni-low'], cfg,\n"
        "                duration_s=1.0)\n"
        "assert r.session.ended == 'completed' and r.session.ticks == 85, r\n"
    )
    subprocess.run([sys.executable, "-c", code], check=True)

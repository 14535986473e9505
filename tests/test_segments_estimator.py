"""n segments, estimated: one pattern per segment, n curvature targets in the dataset, one LSTM
with n outputs (per-segment models as its baseline), one ONNX step with n outputs, and the
controller closing its loop on that estimate on the 2-segment twin."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import torch
from installed_cli import skinlearn
from stand_ins import twin_calibration

from skinlearn.control.estimator import OnnxEstimator
from skinlearn.data.build import BuildSettings, build_dataset, segment_curvatures_np
from skinlearn.data.schema import DatasetError, Manifest
from skinlearn.deploy.export import check_parity, export_onnx
from skinlearn.kinematics import quat_from_axis_angle, segment_curvatures
from skinlearn.record.patterns import PatternConfig, generate, generate_segments
from skinlearn.record.session import SessionConfig, record
from skinlearn.rig.sim import SimRig
from skinlearn.sim.config import TwinConfig
from skinlearn.train.config import TrainConfig
from skinlearn.train.model import CurvatureEnsemble, CurvatureLSTM
from skinlearn.train.sweep import fit, segment_features


# -- patterns and targets ----------------------------------------------------------------------
def test_each_segment_gets_its_own_pattern_and_segment_one_the_single_one() -> None:
    cfg = PatternConfig(kind="bi", duration_s=20.0, seed=5)
    two = generate_segments(cfg, 2)
    one = generate(cfg)
    assert two.duration_s == one.duration_s and two.warmup_end_s == one.warmup_end_s
    ts = np.arange(0.0, two.duration_s, 0.05)
    d = np.array([two.at(t) for t in ts])
    assert d.shape == (len(ts), 4)
    assert np.array_equal(d[:, :2], np.array([one.at(t) for t in ts]))
    after = ts >= two.warmup_end_s
    assert not np.array_equal(d[after, :2], d[after, 2:])  # the segments move independently
    assert two.command(two.duration_s) is None
    assert generate_segments(cfg, 1) == one


def test_vectorised_segment_curvatures_equal_the_per_frame_ones() -> None:
    rng = np.random.default_rng(1)
    normal = (0.0, 1.0, 0.0)
    frames = []
    for _ in range(50):
        base = quat_from_axis_angle(tuple(rng.normal(size=3)), float(rng.uniform(-3, 3)))
        qs = [base]
        for _ in range(3):  # bend about the normal in the previous body's frame, plus noise
            bend = quat_from_axis_angle(normal, float(rng.uniform(-2.5, 2.5)))
            from skinlearn.kinematics import quat_mul

            qs.append(quat_mul(qs[-1], bend))
        frames.append(qs)
    arr = np.array(frames)
    got = segment_curvatures_np(arr, np.array(normal))
    want = np.array([segment_curvatures(f, normal) for f in frames])
    assert np.allclose(got, want, atol=1e-12)
    assert np.allclose(-segment_curvatures_np(-arr, np.array(normal)), -want, atol=1e-12)


def test_a_manifest_target_may_name_several_outputs_but_only_target_channels() -> None:
    from skinlearn.data.build import recording_channels

    channels = recording_channels(("A1", "B1", "A2", "B2"), ("A1", "B1", "A2", "B2"), 2)
    names = [c.name for c in channels if c.kind == "target"]
    assert names == ["curvature_rad", "curvature_rad1", "curvature_rad2"]
    m = Manifest("x", 85.0, ("pwm_a1",), "curvature_rad1,curvature_rad2", channels=channels)
    assert m.outputs == ("curvature_rad1", "curvature_rad2")
    for bad in ("curvature_rad1,pwm_a1", "curvature_rad1,curvature_rad1", "nope"):
        with pytest.raises(DatasetError, match="target"):
            Manifest("x", 85.0, ("pwm_a1",), bad, channels=channels)


@pytest.fixture(scope="module")
def two_segment_set(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Two short 2-segment bi sessions (table, hanging) and a test session, built."""
    root = tmp_path_factory.mktemp("n2")
    paths = []
    for i, mounting in enumerate(("table", "hanging", "table")):
        rig = SimRig(TwinConfig(seed=40 + i, segments=2, mounting=mounting))  # type: ignore[arg-type]
        pattern = PatternConfig(kind="bi", duration_s=12.0, seed=40 + i, warmup=False)
        path = root / f"s{i}.mcap"
        record(rig, generate_segments(pattern, 2), path, SessionConfig(rate_hz=85.0))
        paths.append(path)
    build_dataset(paths, root / "data", BuildSettings(test=("s2",)), on_warning=lambda w: None)
    return root / "data"


def test_the_build_gives_each_segments_curvature_from_the_ring_bodies(
    two_segment_set: Path,
) -> None:
    m = Manifest.from_json((two_segment_set / "manifest.json").read_text())
    assert m.target == "curvature_rad1,curvature_rad2"
    assert m.features == (
        *(f"pwm_{c}" for c in ("a1", "b1", "a2", "b2")),
        *(f"skin_{c}" for c in ("a1", "b1", "a2", "b2")),
    )
    t = pd.read_parquet(two_segment_set / "ticks.parquet")
    v = t["valid"].to_numpy()
    assert v.mean() > 0.95
    total = t["curvature_rad"][v]
    parts = t["curvature_rad1"][v] + t["curvature_rad2"][v]
    assert np.abs(total - parts).max() < 1e-3  # base→tip is the segments' sum (PCC, planar)
    for col in ("curvature_rad1", "curvature_rad2"):  # both segments bend both ways
        q = t[col][v]
        assert q.max() > 0.2 and q.min() < -0.2
        assert t[col][~v].isna().all()


# -- the model -------------------------------------------------------------------------------
def test_n_output_lstm_step_matches_forward_and_ensemble_and_onnx(tmp_path: Path) -> None:
    torch.manual_seed(0)
    members = [CurvatureLSTM(5, 8, 0.0, True, 3) for _ in range(2)]
    for m in members:
        m.out_mean.copy_(torch.tensor([0.1, -0.2, 0.3]))
        m.out_std.copy_(torch.tensor([0.5, 1.5, 2.0]))
    x = torch.randn(1, 40, 5)
    for model in (members[0], CurvatureEnsemble(members)):
        model.eval()
        y, _ = model(x)
        assert y.shape == (1, 40, 3)
        state = model.initial_state(1)
        steps = []
        for t in range(40):
            q, state = model.step(x[:, t], state)
            steps.append(q)
        assert torch.allclose(torch.stack(steps, 1), y, atol=1e-5)
        path = tmp_path / f"m{type(model).__name__}.onnx"
        names = ",".join(f"f{i}" for i in range(5))
        export_onnx(model, path, {"features": names, "rate_hz": "85", "outputs": "3",
                                  "hidden_size": str(model.hidden)})  # fmt: skip
        est = OnnxEstimator(path, warmup_steps=0)
        assert est.outputs == 3
        q = est.step([0.0] * 5)
        assert isinstance(q, tuple) and len(q) == 3
        if isinstance(model, CurvatureEnsemble):
            assert isinstance(est.sigma, tuple) and len(est.sigma) == 3
        worst = check_parity(model, path, x[0].numpy())
        assert worst <= 1e-5


def test_an_onnx_model_whose_outputs_metadata_disagrees_is_refused(tmp_path: Path) -> None:
    from skinlearn.control.estimator import EstimatorError

    model = CurvatureLSTM(2, 4, 0.0, False, 2).eval()
    path = tmp_path / "m.onnx"
    export_onnx(model, path, {"features": "a,b", "rate_hz": "85", "hidden_size": "4"})
    with pytest.raises(EstimatorError, match="outputs 1"):
        OnnxEstimator(path, warmup_steps=0)


def test_segment_features_pick_each_segments_channels() -> None:
    f = ("pwm_a1", "pwm_b1", "pwm_a2", "skin_a1", "skin_b1", "skin_a2", "skin_b2", "skin_a12")
    assert segment_features(f, 0) == ("pwm_a1", "pwm_b1", "skin_a1", "skin_b1")
    assert segment_features(f, 1) == ("pwm_a2", "skin_a2", "skin_b2")
    assert segment_features(f, 11) == ("skin_a12",)


def test_one_model_with_two_outputs_and_the_per_segment_baseline(
    two_segment_set: Path, tmp_path: Path
) -> None:
    report = fit(two_segment_set, tmp_path / "m", TrainConfig(hidden=8, max_epochs=30))
    m = report.chosen.metrics
    assert report.chosen.model.n_outputs == 2
    per = m["test_rmse_deg_per_output"]
    assert set(per) == {"curvature_rad1", "curvature_rad2"}
    # the overall RMSE is over both outputs: between them, the root of their mean square
    assert m["test_rmse_deg"] == pytest.approx(math.sqrt((per["curvature_rad1"] ** 2 +
                                                          per["curvature_rad2"] ** 2) / 2),
                                               rel=0.05)  # fmt: skip
    rows = m["per_segment_baseline"]
    assert [r["target"] for r in rows] == ["curvature_rad1", "curvature_rad2"]
    assert rows[1]["features"] == ["pwm_a2", "pwm_b2", "skin_a2", "skin_b2"]
    assert all(math.isfinite(r["test_rmse_deg"]) for r in rows)
    for i in (1, 2):
        cfg = json.loads((tmp_path / "m" / "per-segment" / f"s{i}" / "config.json").read_text())
        assert cfg["model"]["outputs"] == 1 and len(cfg["features"]) == 4
    saved = json.loads((tmp_path / "m" / "config.json").read_text())
    assert saved["model"]["outputs"] == 2


# -- end to end through the installed command ------------------------------------------------
def test_record_build_train_deploy_run_on_a_two_segment_twin(tmp_path: Path) -> None:
    """The user's chain on a 2-segment twin rig TOML: every step exits 0, the bundle's ONNX
    gives two curvatures, and ``run`` closes the loop on them (not on motion capture)."""
    rig = tmp_path / "twin2.toml"
    rig.write_text('kind = "sim"\n\n[twin]\nsegments = 2\nmounting = "hanging"\n')
    raw = tmp_path / "raw"
    for seed in (1, 2):
        p = skinlearn("record", "--rig", rig, "--pattern", "bi", "--duration", "8",
                      "--no-warmup", "--seed", seed, "--out", raw / f"s{seed}.mcap")  # fmt: skip
        assert p.returncode == 0, p.stderr
    p = skinlearn("dataset", "build", raw, "--out", tmp_path / "data", "--test", "s2")
    assert p.returncode == 0, p.stderr
    p = skinlearn("train", tmp_path / "data", "--out", tmp_path / "model", "--hidden", "8",
                  "--max-epochs", "10", "--jobs", "1", "--json")  # fmt: skip
    assert p.returncode == 0, p.stderr
    out = json.loads(p.stdout[p.stdout.index("{") :])
    assert len(out["per_segment_baseline"]) == 2
    assert set(out["candidates"][0]["test_rmse_deg_per_output"]) == {
        "curvature_rad1",
        "curvature_rad2",
    }
    cal = twin_calibration().save(tmp_path / "calibration.json")
    p = skinlearn("deploy", tmp_path / "model", "--calibration", cal, "--out", tmp_path / "b")
    assert p.returncode == 0, p.stderr
    est = OnnxEstimator(tmp_path / "b" / "model.onnx")
    assert est.outputs == 2 and est.features[:4] == ("pwm_a1", "pwm_b1", "pwm_a2", "pwm_b2")
    p = skinlearn("run", tmp_path / "b", "--rig", rig, "--trajectory", "s-bend", "--duration",
                  "4", "--no-warmup", "--out", tmp_path / "run.mcap", "--no-plot",
                  "--json")  # fmt: skip
    assert p.returncode == 0, p.stderr
    result = json.loads(p.stdout[p.stdout.index("{") :])
    assert len(result["segments"]) == 2
    for seg in result["segments"]:
        assert math.isfinite(seg["rmse_estimation_mocap_deg"])
    # a single-segment twin cannot run a two-output model: one line, non-zero
    p = skinlearn("run", tmp_path / "b", "--duration", "2", "--no-warmup", "--out",
                  tmp_path / "run1.mcap", "--no-plot")  # fmt: skip
    assert p.returncode == 2 and "Traceback" not in p.stderr
    assert "the model estimates 2 segment(s), the twin has 1" in " ".join(p.stderr.split())


# -- calibrate-pwm per segment ------------------------------------------------------------------
def test_calibrate_pwm_calibrates_every_segment_against_the_twins_k_and_d(tmp_path: Path) -> None:
    """On a 2-segment twin lying on a table: one session and one calibration per segment,
    each segment's K and D (against the twin's true torque) within the single-segment test's
    bounds of the twin's own (hanging: tests/test_calibrate_gravity.py)."""
    rig = tmp_path / "twin2.toml"
    rig.write_text('kind = "sim"\n\n[twin]\nsegments = 2\n')
    p = skinlearn("calibrate-pwm", "--rig", rig, "--out", tmp_path / "cal.mcap",
                  "--calibration", tmp_path / "cal.json", "--no-plot", "--json")  # fmt: skip
    assert p.returncode == 0, p.stderr
    out = json.loads(p.stdout[p.stdout.index('{"segments"') :])
    true = TwinConfig().segment
    assert [s["segment"] for s in out["segments"]] == [1, 2]
    for i, seg in enumerate(out["segments"], start=1):
        assert (tmp_path / f"cal-seg{i}.json").is_file() and (
            tmp_path / f"cal-seg{i}.mcap"
        ).is_file()
        for step in seg["step_fits"].values():
            assert step["K_true_torque"] == pytest.approx(true.stiffness_nm_per_rad, rel=0.03)
            assert step["D_true_torque"] == pytest.approx(true.damping_nms_per_rad, rel=0.10)


# -- the hardware config -------------------------------------------------------------------------
def test_a_hardware_rig_names_its_ring_bodies_and_two_compartments_per_segment(
    tmp_path: Path,
) -> None:
    from skinlearn.config import ConfigError
    from skinlearn.rig.hardware import HardwareRig
    from skinlearn.rig.open import load_rig_config

    ok = tmp_path / "rig.toml"
    ok.write_text(
        'kind = "hardware"\n[valves]\ncompartments = ["A1", "B1", "A2", "B2"]\n'
        '[skin]\nrate_hz = 200\nchannels = ["A1", "B1", "A2", "B2"]\n'
        '[mocap]\nring_bodies = ["base", "ring1", "tip"]\n'
    )
    info = HardwareRig(load_rig_config(ok)).info
    assert info.ring_bodies == ("base", "ring1", "tip")
    assert (info.base_body, info.tip_body) == ("base", "tip")
    assert len(info.compartments) == 4 and len(info.skin_channels) == 4
    bad = tmp_path / "bad.toml"
    bad.write_text('kind = "hardware"\n[mocap]\nring_bodies = ["base", "ring1", "tip"]\n')
    with pytest.raises(ConfigError, match=r"valves\.compartments needs 4"):
        load_rig_config(bad)
    twice = tmp_path / "twice.toml"
    twice.write_text('kind = "hardware"\n[mocap]\nring_bodies = ["base", "base"]\n')
    with pytest.raises(ConfigError, match="distinct"):
        load_rig_config(twice)


# -- the demo's section ----------------------------------------------------------------------------
def test_the_demo_section_puts_each_segment_beside_the_papers_figures() -> None:
    from types import SimpleNamespace as NS

    from skinlearn.demo import SegmentEstimate, estimated_section

    metrics = {
        "test_rmse_deg": 1.0,
        "test_rmse_deg_per_output": {"curvature_rad1": 0.9, "curvature_rad2": 1.1},
        "per_segment_baseline": [
            {"target": "curvature_rad1", "test_rmse_deg": 1.4},
            {"target": "curvature_rad2", "test_rmse_deg": 1.6},
        ],
    }
    report = NS(chosen=NS(metrics=metrics, config=NS(hidden=30)))
    seg = [NS(rmse_tracking_mocap_deg=2.0, rmse_estimation_mocap_deg=1.5),
           NS(rmse_tracking_mocap_deg=3.0, rmse_estimation_mocap_deg=2.5)]  # fmt: skip
    run = NS(segments=seg, saturated_fraction=0.01, theta_min=(0.1,) * 6, theta_max=(0.5,) * 6)
    est = SegmentEstimate(
        {"train": 10, "alpha": 2, "beta": 2, "test": 3},
        report,
        3e-7,
        {("hanging", "uni-low"): run, ("table", "s-bend"): run},  # type: ignore[dict-item]
    )
    text = "\n".join(estimated_section(est, 120.0))
    assert "| 1 | 0.900° | 1.400° | 1.95° |" in text
    assert "| 2 | 1.100° | 1.600° | 1.95° |" in text
    assert "| hanging | uni-low | 4.35° / 2.78° | 2.00° / 1.50° | 3.00° / 2.50° |" in text
    assert "| table | s-bend | — |" in text and "| yes |" in text
    assert "parity 3.0e-07 rad" in text and "17 points" in text


@pytest.mark.slow
def test_the_demo_estimator_section_records_and_runs_on_the_demos_plant(tmp_path: Path) -> None:
    """On the rod (``make demo PLANT=rod SEGMENTS=2``) every session of the section, recorded
    or closed-loop, comes from a 2-segment rod, and the report says so; small plan."""
    from mcap.reader import make_reader

    from skinlearn.demo import DemoPlan, estimated_section, run_segments_estimated
    from skinlearn.sim.config import PlantConfig

    plan = DemoPlan({}, {}, {}, (30,), 2, 2.0, seg_sessions=1, seg_duration_s=12.0)
    cal = twin_calibration().save(tmp_path / "calibration.json")
    est = run_segments_estimated(
        tmp_path, cal, plan, say=lambda m: None, plant=PlantConfig(kind="rod")
    )
    files = sorted((tmp_path / "raw").glob("*.mcap")) + sorted((tmp_path / "runs").glob("*.mcap"))
    assert len(files) == 3 + 2 * 5
    for path in files:
        with open(path, "rb") as f:
            meta = {m.name: m.metadata for m in make_reader(f).iter_metadata()}
        assert "rod plant, 2 segment(s)" in meta["session"]["rig"], path.name
    assert est.plant == "rod" and len(est.runs) == 10
    assert all(
        math.isfinite(s.rmse_tracking_mocap_deg) for r in est.runs.values() for s in r.segments
    )
    assert "A 2-segment bi set on the rod plant" in "\n".join(estimated_section(est, 2.0))

"""Seed ensembles: the mean and σ̂, their calibration on α, training and choosing on the
ensemble's β, the one-step ONNX export with σ̂, evaluate's ±2σ̂ coverage, and the runner
venting when σ̂ rises (a skin channel saturating on the twin)."""

from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path

import numpy as np
import onnx
import pytest
import torch
from installed_cli import skinlearn
from stand_ins import twin_calibration
from twin_data import small

from skinlearn.control.bundle import load_bundle
from skinlearn.control.config import ControllerConfig
from skinlearn.control.estimator import OnnxEstimator
from skinlearn.control.runner import RunResult, run_trajectory
from skinlearn.control.safety import Watchdog
from skinlearn.control.schema import CONTROL
from skinlearn.control.trajectory import PRESETS
from skinlearn.deploy.export import check_parity, deploy
from skinlearn.frames import SkinFrame
from skinlearn.record.inspect import read_session
from skinlearn.record.session import SessionFault, TickFault
from skinlearn.rig.sim import SimRig
from skinlearn.train.artifacts import load_metrics, load_model
from skinlearn.train.config import TrainConfig
from skinlearn.train.data import blocks, load
from skinlearn.train.model import CurvatureEnsemble, CurvatureLSTM, calibrate_sigma
from skinlearn.train.score import coverage, predict, predict_spread, predict_steps

K = 3
TRAIN_ARGS = ("--hidden", "8,12", "--ensemble", str(K), "--max-epochs", "40", "--val-every", "2",
              "--window", "64", "--batch", "6", "--jobs", "1", "--no-baselines")  # fmt: skip


def _members(
    k: int = K, hidden: int = 6, n_inputs: int = 2, linear_path: bool = False
) -> list[CurvatureLSTM]:
    out = []
    for seed in range(k):
        torch.manual_seed(seed)
        m = CurvatureLSTM(n_inputs, hidden, dropout=0.0, linear_path=linear_path).eval()
        if m.linear is not None:
            torch.nn.init.normal_(m.linear.weight)
        m.in_mean.copy_(torch.tensor([0.5, 500.0]))
        m.in_std.copy_(torch.tensor([0.3, 100.0]))
        m.out_mean.fill_(0.1)
        m.out_std.fill_(0.4)
        out.append(m)
    return out


def test_mean_and_spread_are_the_members_mean_and_sample_std() -> None:
    members = _members()
    ens = CurvatureEnsemble(members).eval()
    ens.sigma_scale.fill_(1.7)
    x = torch.rand(2, 50, 2) * torch.tensor([1.0, 1000.0])
    each = torch.stack([m(x)[0] for m in members], -1).double()
    mean, sigma = ens.spread(ens.forward_members(x)[0])
    want = each.mean(-1)
    want_sigma = 1.7 * torch.sqrt(((each - want[..., None]) ** 2).sum(-1) / (K - 1))
    assert torch.allclose(mean.double(), want, atol=1e-6)
    assert torch.allclose(sigma.double(), want_sigma, atol=1e-6)
    assert torch.allclose(ens(x)[0].double(), want, atol=1e-6)
    # step by step with the members' states side by side: the same numbers
    state = ens.initial_state(2)
    assert state[0].shape == (2, K * 6)
    for t in range(50):
        q, s, state = ens.step_spread(x[:, t], state)
        assert torch.allclose(q.double(), want[:, t], atol=1e-5)
        assert torch.allclose(s.double(), want_sigma[:, t], atol=1e-5)


def test_linear_path_adds_a_linear_map_of_the_normalised_inputs() -> None:
    (m,) = _members(1, linear_path=True)
    assert m.linear is not None
    with torch.no_grad():
        m.head.weight.zero_()
        m.head.bias.fill_(0.25)
    x = torch.rand(1, 20, 2) * torch.tensor([1.0, 1000.0])
    with torch.no_grad():
        z = (x - m.in_mean) / m.in_std
        want = 0.1 + 0.4 * (0.25 + z @ m.linear.weight[0])  # q̄ + s_q (b + vᵀz)
        assert torch.allclose(m(x)[0], want, atol=1e-6)
    q, _ = m.step(x[:, 3], m.initial_state(1))
    assert float(q[0]) == pytest.approx(float(want[0, 3]), abs=1e-6)


@pytest.mark.parametrize("linear_path", [False, True])
@pytest.mark.parametrize("k", [1, 4])
def test_onnx_step_matches_torch_for_single_models_and_ensembles(
    k: int, linear_path: bool, tmp_path: Path
) -> None:
    from skinlearn.deploy.export import export_onnx, synthetic_inputs

    parts = _members(k, linear_path=linear_path)
    model = parts[0] if k == 1 else CurvatureEnsemble(parts)
    if isinstance(model, CurvatureEnsemble):
        model.sigma_scale.fill_(2.5)
    meta = {"features": "pwm_a,skin_a", "rate_hz": "85.0", "hidden_size": str(model.hidden)}
    export_onnx(model, tmp_path / "m.onnx", meta)
    x = synthetic_inputs(model, ("pwm_a", "skin_a"), 500)
    assert check_parity(model, tmp_path / "m.onnx", x) <= 1e-5
    assert OnnxEstimator(tmp_path / "m.onnx").has_sigma == (k > 1)


def test_members_must_share_shape_and_normalisation() -> None:
    a, b = _members(2)
    b.in_mean.fill_(3.0)
    with pytest.raises(ValueError, match="normalisation"):
        CurvatureEnsemble([a, b])
    with pytest.raises(ValueError, match="at least 2"):
        CurvatureEnsemble([a])
    with pytest.raises(ValueError, match="hidden"):
        CurvatureEnsemble([a, _members(1, hidden=4)[0]])


def test_sigma_scale_puts_95_percent_of_the_errors_inside_two_sigma() -> None:
    rng = np.random.default_rng(0)
    spread = torch.from_numpy(rng.uniform(0.01, 0.02, 10_000))
    err = torch.from_numpy(rng.standard_normal(10_000)) * 3 * spread  # errors 3× the spread
    s = calibrate_sigma(err, spread)
    # |e| / (2·spread) = 1.5·|N(0, 1)|, whose 95 % quantile is 1.5 · 1.95996
    assert s == pytest.approx(1.5 * 1.95996, rel=0.03)
    inside = (err.abs() <= 2 * s * spread).double().mean()
    assert float(inside) == pytest.approx(0.95, abs=0.002)
    with pytest.raises(ValueError, match="no spread"):
        calibrate_sigma(err, torch.zeros_like(spread))


def test_config_refuses_an_unbounded_ensemble() -> None:
    with pytest.raises(ValueError, match="ensemble"):
        TrainConfig(ensemble=0)
    with pytest.raises(ValueError, match="ensemble"):
        TrainConfig(ensemble=1000)


@pytest.fixture(scope="module")
def model_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("ens") / "m"
    proc = skinlearn("train", small(), "--out", out, *TRAIN_ARGS, "--json")
    assert proc.returncode == 0, proc.stderr
    summary = json.loads(proc.stdout)
    assert [c["hidden"] for c in summary["candidates"]] == [8, 12]
    return out


def test_train_chooses_on_the_ensembles_beta_and_saves_every_member(model_dir: Path) -> None:
    m = load_metrics(model_dir)
    assert m["ensemble"] == K and len(m["members"]) == K
    assert [r["seed"] for r in m["members"]] == [0, 1, 2]
    cands = {int(h): b for h, b in m["candidates"].items()}
    assert m["chosen_hidden"] == min(cands, key=lambda h: cands[h])
    model, config = load_model(model_dir)
    assert isinstance(model, CurvatureEnsemble) and model.size == K
    assert config["model"]["members"] == K and config["train"]["ensemble"] == K
    # the saved β score is the mean's, not a member's: recompute it
    table, manifest = load(small())
    beta = blocks(table, tuple(manifest.features), "beta", context=True)
    preds = predict(model, beta)
    err = np.concatenate([(p - b.y_rad)[b.valid] for b, p in zip(beta, preds, strict=True)])
    assert math.degrees(float(np.sqrt(np.mean(err**2)))) == pytest.approx(
        m["beta_rmse_deg"], rel=1e-6
    )
    member_beta = [r["beta_rmse_deg"] for r in m["members"]]
    assert len(set(member_beta)) == K  # the seeds differ
    # σ̂ calibrated on α: 95 % of the α errors within ±2σ̂
    assert m["sigma_scale"] > 0
    assert m["sigma_coverage_2"]["alpha"] == pytest.approx(0.95, abs=0.01)
    history = json.loads((model_dir / "history.json").read_text())
    assert [h["seed"] for h in history["members"]] == [0, 1, 2]


def test_evaluate_reports_the_two_sigma_coverage(model_dir: Path) -> None:
    proc = skinlearn("evaluate", model_dir, small(), "--json")
    assert proc.returncode == 0, proc.stderr
    ev = json.loads(proc.stdout)
    assert ev["members"] == K and ev["split"] == "test"
    model, _ = load_model(model_dir)
    table, manifest = load(small())
    test = blocks(table, tuple(manifest.features), "test", context=True)
    mean, sigma = predict_spread(model, test)
    assert ev["sigma_coverage_2"] == pytest.approx(coverage(test, mean, sigma), abs=2e-3)
    _, step_sigma = predict_steps(model, test)
    assert step_sigma is not None
    assert max(float(np.abs(a - b).max()) for a, b in zip(step_sigma, sigma, strict=True)) < 1e-5
    text = skinlearn("evaluate", model_dir, small())
    assert "rows with |error| ≤ 2σ̂" in text.stdout


def test_the_report_table_carries_every_seed_and_the_choice(
    model_dir: Path, tmp_path: Path
) -> None:
    """``model_table`` (the demo's real-data section) reads the model folder: the chosen
    ensemble's test, each member's, their mean, the best candidate and the choice's distance
    from it; ``add_real_data`` appends it to a report and says where it was read from."""
    from skinlearn.demo import add_real_data
    from skinlearn.train import TrainError
    from skinlearn.train.table import model_table

    m = load_metrics(model_dir)
    lines = model_table([model_dir], ["small"])
    row = next(line for line in lines if line.startswith("| small | ") and "member(s)" in line)
    seeds = [r["test_rmse_deg"] for r in m["members"]]
    assert f"**{m['test_rmse_deg']:.3f}** ({K} member(s))" in row
    assert ", ".join(f"{x:.3f}" for x in seeds) in row
    assert f"| {sum(seeds) / K:.3f} " in row
    tests = {h: load_metrics(model_dir / "candidates" / f"h{h}")["test_rmse_deg"] for h in (8, 12)}
    best = min(tests, key=lambda h: tests[h])
    assert f"{tests[best]:.3f} (H = {best})" in row
    assert f"{100 * (m['test_rmse_deg'] / tests[best] - 1):+.1f} %" in row
    per_h = [
        line
        for line in lines
        if line.startswith("| small | 8 |") or line.startswith("| small | 12 |")
    ]
    assert len(per_h) == 2
    report = tmp_path / "report.md"
    report.write_text("# twin\n")
    add_real_data(report, [model_dir], lines)
    text = report.read_text()
    assert text.startswith("# twin\n") and f"Read from `{model_dir}`" in text and row in text
    with pytest.raises(TrainError, match=r"metrics\.json: missing"):
        model_table([tmp_path])


@pytest.fixture(scope="module")
def bundle(model_dir: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    cal = twin_calibration().save(tmp_path_factory.mktemp("cal") / "calibration.json")
    out = tmp_path_factory.mktemp("bundle") / "b"
    rep = deploy(model_dir, cal, out)
    assert rep.members == K and rep.parity_max_rad <= 1e-5
    return out


def test_the_ensemble_is_one_onnx_step_with_sigma_matching_torch(
    bundle: Path, model_dir: Path
) -> None:
    proto = onnx.load(str(bundle / "model.onnx"))
    assert [o.name for o in proto.graph.output] == ["y", "h_out", "c_out", "sigma"]
    assert sum(n.op_type == "LSTM" for n in proto.graph.node) == 1
    meta = {p.key: p.value for p in proto.metadata_props}
    model, _ = load_model(model_dir)
    assert isinstance(model, CurvatureEnsemble)
    assert meta["members"] == str(K) and int(meta["hidden_size"]) == model.hidden
    # independent of deploy's own check: onnxruntime against the torch ensemble, mean and σ̂
    est = OnnxEstimator(bundle / "model.onnx", warmup_steps=0)
    table, manifest = load(small())
    x = table.loc[table["split"] == "test", list(manifest.features)].to_numpy(np.float32)
    state = model.initial_state(1)
    worst = 0.0
    for row in x:
        q, s, state = model.step_spread(torch.from_numpy(row)[None], state)
        y = est.step(row.tolist())
        assert est.sigma is not None
        worst = max(worst, abs(y - float(q[0])), abs(est.sigma - float(s[0])))
    assert worst <= 1e-5
    assert check_parity(model, bundle / "model.onnx", x) <= 1e-5
    # a different σ̂ scale is caught by the parity check
    model.sigma_scale.mul_(1.5)
    assert check_parity(model, bundle / "model.onnx", x) > 1e-5


def test_watchdog_faults_on_a_large_or_non_finite_sigma() -> None:
    w = Watchdog(math.radians(70), math.radians(5))
    w.check(3, 0.1, 0.0, None, math.radians(4.9))
    w.check(3, 0.1, 0.0, None, None)  # no σ̂: not checked
    with pytest.raises(TickFault, match=r"σ̂ = 5\.10° beyond the limit 5\.00°") as e:
        w.check(3, 0.1, 0.0, None, math.radians(5.1))
    assert e.value.kind == "uncertain"
    with pytest.raises(TickFault) as e:
        w.check(4, 0.1, 0.0, None, math.nan)
    assert e.value.kind == "non_finite"
    with pytest.raises(ValueError, match="sigma_limit_rad"):
        ControllerConfig(sigma_limit_rad=0.0)


class SaturatingSkinRig(SimRig):
    """The twin whose skin channel A reads full scale (1023) from ``after_s`` on: a detached
    or shorted skin."""

    def __init__(self, after_s: float) -> None:
        super().__init__()
        self.after_ns = round(after_s * 1e9)
        self.t0_ns: int | None = None

    def read_skin(self) -> list[SkinFrame]:
        frames = super().read_skin()
        out = []
        for f in frames:
            self.t0_ns = f.host_time_ns if self.t0_ns is None else self.t0_ns
            if f.host_time_ns - self.t0_ns >= self.after_ns:
                f = dataclasses.replace(f, adc=(1023, *f.adc[1:]))
            out.append(f)
        return out


def _run(bundle: Path, rig: SimRig, limit_rad: float, out: Path) -> RunResult:
    b = load_bundle(bundle)
    cfg = dataclasses.replace(b.controller, warmup=False, sigma_limit_rad=limit_rad)
    return run_trajectory(
        rig, b.estimator, b.calibration, PRESETS["uni-low"], cfg, duration_s=6.0, out=out
    )


def test_runner_logs_sigma_and_vents_when_a_saturated_skin_raises_it(
    bundle: Path, tmp_path: Path
) -> None:
    # normal use: σ̂ on every tick's /control message; the session completes under a bound
    # set well above it
    normal = _run(bundle, SimRig(), math.radians(60), tmp_path / "normal.mcap")
    assert normal.session.ended == "completed"
    peak = normal.sigma_max_deg
    assert 0 < normal.sigma_median_deg <= peak < 60
    control = read_session(tmp_path / "normal.mcap").topic(CONTROL.name)
    assert control is not None and len(control) == normal.session.ticks
    sigma = np.array([json.loads(d)["sigma_hat_rad"] for d in control.data])
    assert np.all(sigma > 0) and math.degrees(sigma.max()) == pytest.approx(peak, rel=1e-6)
    # the same bound, 1.5× the normal peak, with skin A reading full scale after 3 s: the
    # members disagree, σ̂ rises past the bound and the runner vents
    limit = math.radians(1.5 * peak)
    with pytest.raises(SessionFault, match="estimate uncertain") as e:
        _run(bundle, SaturatingSkinRig(after_s=3.0), limit, tmp_path / "bad.mcap")
    assert e.value.kind == "uncertain" and e.value.stats.vent == "acknowledged"
    assert 3.0 * 85 <= e.value.stats.ticks < 6.0 * 85
    # without the saturation the same bound holds for the whole run (the fault is σ̂'s)
    again = _run(bundle, SimRig(), limit, tmp_path / "again.mcap")
    assert again.session.ended == "completed"

"""models/NAME/: every artifact written, weights load with weights_only=True, round trip."""

import json
import shutil
import time
from dataclasses import replace
from pathlib import Path

import pytest
import torch
from twin_data import small

from skinlearn.data.schema import DatasetError, manifest_hash
from skinlearn.train import TrainError, artifacts
from skinlearn.train.config import TrainConfig
from skinlearn.train.data import Normalisation
from skinlearn.train.evaluate import evaluate
from skinlearn.train.loop import Status, TrainResult
from skinlearn.train.score import predict
from skinlearn.train.sweep import FitReport, fit, sweep

CFG = TrainConfig(hidden=8, window=64, batch=6, max_epochs=5, val_every=1, patience=50)


Saved = tuple[Path, FitReport]


@pytest.fixture(scope="module")
def saved(tmp_path_factory: pytest.TempPathFactory) -> Saved:
    out = tmp_path_factory.mktemp("models") / "small"
    report = fit(small(), out, CFG)  # one model, of CFG's hidden size
    return out, report


def test_every_artifact_is_written(saved: Saved) -> None:
    out, _ = saved
    for name in (
        "weights.pt", "last.pt", "config.json", "normalisation.json", "metrics.json",
        "history.json", "loss_curve.png", "prediction.png",
    ):  # fmt: skip
        assert (out / name).stat().st_size > 0, name
    for png in ("loss_curve.png", "prediction.png"):
        assert (out / png).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_weights_load_with_weights_only_and_predict_the_same(saved: Saved) -> None:
    out, report = saved
    state = torch.load(out / "weights.pt", weights_only=True)
    assert set(state) >= {"in_mean", "in_std", "out_mean", "out_std", "lstm.weight_ih_l0"}
    last = torch.load(out / "last.pt", weights_only=True)
    assert set(last) == set(state)
    model, config = artifacts.load_model(out)
    chosen = report.chosen
    for split in ("beta", "test"):
        a = predict(model, chosen.blocks[split])
        b = chosen.predictions[split]
        for x, y in zip(a, b, strict=True):
            assert abs(x - y).max() <= 1e-6  # float32 arithmetic, same weights
    assert config["features"] == ["pwm_a", "skin_a"]
    assert config["model"]["hidden"] == model.hidden == 8
    assert TrainConfig(**config["train"]) == CFG
    assert Normalisation.from_json((out / "normalisation.json").read_text()) == chosen.normalisation
    torch.testing.assert_close(model.in_mean, torch.tensor(chosen.normalisation.mean))


def test_metrics_json(saved: Saved) -> None:
    out, report = saved
    m = json.loads((out / "metrics.json").read_text())
    assert m["manifest_sha256"] == manifest_hash(small())
    assert m["beta_rmse_deg"] == pytest.approx(report.chosen.metrics["beta_rmse_deg"])
    assert m["test_rmse_deg"] > 0 and m["alpha_rmse_deg"] > 0
    assert m["iterations"] == 5 * m["iterations_per_epoch"] and m["epochs"] == 5
    assert m["train_wall_s"] > 0
    assert set(m["baselines"]) == {"static polynomial", "lagged ridge (NARX)"}
    h = json.loads((out / "history.json").read_text())
    assert len(h["loss"]) == m["iterations"] and len(h["validations"]) == 5


def test_evaluate_matches_training_scores(saved: Saved) -> None:
    out, report = saved
    ev = evaluate(out, small())
    assert ev.split == "test"
    assert ev.rmse_deg == pytest.approx(report.chosen.metrics["test_rmse_deg"], abs=1e-4)
    assert ev.max_difference_deg < 1e-3
    assert ev.rmse_deg == pytest.approx(ev.full_sequence_rmse_deg, abs=1e-5)
    beta = evaluate(out, small(), split="beta")
    assert beta.rmse_deg == pytest.approx(report.chosen.metrics["beta_rmse_deg"], abs=1e-4)


def test_sweep_saves_candidates_and_picks_smallest_beta(tmp_path: Path) -> None:
    report = fit(small(), tmp_path / "m", CFG, hidden=(4, 8), baselines=False)
    betas = {r.config.hidden: r.metrics["beta_rmse_deg"] for r in report.candidates}
    assert report.chosen.config.hidden == min(betas, key=lambda h: betas[h])
    for h in (4, 8):
        assert (tmp_path / "m" / "candidates" / f"h{h}" / "weights.pt").exists()
    m = json.loads((tmp_path / "m" / "metrics.json").read_text())
    assert m["chosen_hidden"] == report.chosen.config.hidden
    assert m["candidates"] == {str(h): b for h, b in betas.items()}


def test_parallel_sweep_gives_the_sequential_results(tmp_path: Path) -> None:
    seen: dict[str, list[Status]] = {}

    def progress(label: str, s: Status) -> None:
        seen.setdefault(label, []).append(s)

    one = fit(small(), tmp_path / "a", CFG, hidden=(4, 8), baselines=False)
    two = fit(small(), tmp_path / "b", CFG, hidden=(4, 8), baselines=False, jobs=2,
              progress=progress)  # fmt: skip
    assert [r.config.hidden for r in two.candidates] == [4, 8]
    for r1, r2 in zip(one.candidates, two.candidates, strict=True):
        assert r2.metrics["beta_rmse_deg"] == r1.metrics["beta_rmse_deg"]
        assert r2.metrics["iterations"] == r1.metrics["iterations"]
        for k, v in r1.model.state_dict().items():
            assert torch.equal(v, r2.model.state_dict()[k]), k
    assert sorted(seen) == ["H=4", "H=8"]
    for label, statuses in seen.items():  # the last report of each candidate says it is done
        assert statuses[-1].done and not any(s.done for s in statuses[:-1])
        h = int(label.removeprefix("H="))
        assert statuses[-1].iteration == two.candidates[(4, 8).index(h)].metrics["iterations"]


def test_parallel_ensemble_gives_the_sequential_ensemble(tmp_path: Path) -> None:
    """Members trained in two worker processes are the members trained here, bit for bit,
    and each member's progress is reported under its own label."""
    cfg = replace(CFG, ensemble=2, max_epochs=2)
    seen: dict[str, list[Status]] = {}
    one = fit(small(), tmp_path / "a", cfg, hidden=(4,), baselines=False)
    two = fit(small(), tmp_path / "b", cfg, hidden=(4,), baselines=False, jobs=2,
              progress=lambda label, s: seen.setdefault(label, []).append(s))  # fmt: skip
    assert sorted(seen) == ["H=4 s0", "H=4 s1"]
    assert all(st[-1].done for st in seen.values())
    assert two.chosen.metrics["beta_rmse_deg"] == one.chosen.metrics["beta_rmse_deg"]
    for k, v in one.chosen.model.state_dict().items():
        assert torch.equal(v, two.chosen.model.state_dict()[k]), k


def test_each_ensemble_candidate_is_combined_once_and_its_early_folder_is_the_final_one(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """A sweep of ensembles saves each candidate as its last member comes in; the choice
    afterwards takes that combined model as it is (one ``ensemble`` call per candidate) and
    only rewrites its metrics.json, whose weights are those of the chosen folder."""
    from skinlearn.train import sweep as sweep_module

    calls: list[int] = []
    combine = sweep_module.ensemble

    def counted(members: list[TrainResult]) -> TrainResult:
        calls.append(members[0].config.hidden)
        return combine(members)

    monkeypatch.setattr(sweep_module, "ensemble", counted)
    cfg = replace(CFG, ensemble=2, max_epochs=2)
    rep = fit(small(), tmp_path / "m", cfg, hidden=(4, 8), baselines=False)
    assert sorted(calls) == [4, 8]
    chosen = rep.chosen.config.hidden
    saved = torch.load(tmp_path / "m" / "candidates" / f"h{chosen}" / artifacts.WEIGHTS)
    for k, v in rep.chosen.model.state_dict().items():
        assert torch.equal(v, saved[k]), k
    doc = json.loads((tmp_path / "m" / "candidates" / "h4" / "metrics.json").read_text())
    assert doc["chosen_hidden"] == chosen and doc["ensemble"] == 2


def test_datasets_with_one_folder_name_are_told_apart_and_one_given_twice_is_refused(
    tmp_path: Path,
) -> None:
    """Two datasets both called ``uni`` (in different folders) are two sets of candidates,
    each keyed by its path; the same dataset twice is a mistake, said in one line."""
    for where in ("a", "b"):
        shutil.copytree(small(), tmp_path / where / "uni")
    data = [tmp_path / "a" / "uni", tmp_path / "b" / "uni"]
    seen: set[str] = set()
    cfg = replace(CFG, max_epochs=1)
    rep = sweep(data, [tmp_path / "ma", tmp_path / "mb"], cfg, hidden=(4, 8), baselines=False,
                progress=lambda label, s: seen.add(label))  # fmt: skip
    assert len(seen) == 4 and all(str(tmp_path) in label for label in seen), seen
    assert [r.out for r in rep.reports] == [tmp_path / "ma", tmp_path / "mb"]
    with pytest.raises(TrainError, match="uni: the dataset is given twice"):
        sweep([data[0], data[0]], [tmp_path / "x", tmp_path / "y"], cfg, hidden=(4,))


def test_a_failing_candidate_in_a_worker_raises_its_error(tmp_path: Path) -> None:
    with pytest.raises(DatasetError, match="no_such_dataset"):
        fit(tmp_path / "no_such_dataset", tmp_path / "m", CFG, hidden=(4, 8), jobs=2)


def test_an_error_stops_the_running_candidates(tmp_path: Path) -> None:
    """A progress callback that fails stops the sweep at once: the workers still training
    (for minutes, with this limit) are stopped, not waited for."""

    def fail(h: int, s: Status) -> None:
        raise RuntimeError("display broke")

    long = replace(CFG, max_epochs=100_000, patience=10**6)
    t0 = time.monotonic()
    with pytest.raises(RuntimeError, match="display broke"):
        fit(small(), tmp_path / "m", long, hidden=(4, 8), jobs=2, progress=fail)
    assert time.monotonic() - t0 < 60  # a full run of either candidate takes far longer


def test_negative_jobs_is_refused(tmp_path: Path) -> None:
    with pytest.raises(TrainError, match="jobs must be >= 0"):
        fit(small(), tmp_path / "m", CFG, hidden=(4, 8), jobs=-1)


def test_prediction_png_names_each_output_by_its_target(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """A model of two outputs: panel (c) shows each output beside its truth, labelled by its
    target's name, each with its own RMSE (here a constant error of 1° and 3°)."""
    import math

    import matplotlib.pyplot as plt
    import numpy as np

    from skinlearn.train.data import Block

    shown = []
    monkeypatch.setattr(plt, "close", lambda fig=None: shown.append(fig))
    t = np.arange(200) / 60.0
    truth = np.stack([0.3 * np.sin(t), -0.2 * np.cos(t)], axis=1)
    block = Block("s1", "test", t, np.zeros((200, 2), np.float32), truth, np.ones(200, bool))
    pred = truth + np.radians([1.0, 3.0])
    png = artifacts.plot_prediction(
        block, pred, ("pwm_a1", "skin_a1"), tmp_path / "p.png",
        targets=("curvature_rad1", "curvature_rad2"),
    )  # fmt: skip
    assert png.stat().st_size > 0
    labels = shown[0].axes[2].get_legend_handles_labels()[1]
    assert labels == [
        "curvature_rad1: motion capture",
        "curvature_rad1: LSTM (RMSE 1.00°)",
        "curvature_rad2: motion capture",
        "curvature_rad2: LSTM (RMSE 3.00°)",
    ]
    shown.clear()
    one = replace(block, y_rad=truth[:, 0])
    artifacts.plot_prediction(one, pred[:, 0], ("pwm_a1", "skin_a1"), tmp_path / "q.png")
    assert shown[0].axes[2].get_legend_handles_labels()[1] == [
        "motion capture",
        f"LSTM (RMSE {math.degrees(math.radians(1.0)):.2f}°)",
    ]

"""The sweep backends and grid without Ray: a failed candidate is reported and the others
kept, where each ran is recorded, a grid of datasets × hidden sizes × rates × seeds gives each
candidate as trained alone and chooses by the mean β over seeds, and the ray backend's
one-line errors (tests/test_train_ray.py runs Ray itself)."""

import json
import math
import os
import signal
import statistics
import subprocess
import sys
import time
from dataclasses import replace
from pathlib import Path

import pytest
import torch
from installed_cli import SKINLEARN, error_line, skinlearn
from ray_cluster import free_port
from twin_data import small
from typer.testing import CliRunner

from skinlearn.cli import app
from skinlearn.train import TrainError, backends
from skinlearn.train.backends import Task, run
from skinlearn.train.config import TrainConfig
from skinlearn.train.loop import train
from skinlearn.train.sweep import fit

CFG = replace(TrainConfig(), max_epochs=3, val_every=1, batch=4, window=64)
FAST = ["--max-epochs", "3", "--val-every", "1", "--batch", "4", "--window", "64"]
DIVERGES = 1e30  # a learning rate whose loss is NaN by the second iteration


def test_a_failed_task_does_not_stop_the_others_in_the_pool() -> None:
    tasks = [Task("bad", replace(CFG, hidden=4, lr=DIVERGES), small()),
             Task("good", replace(CFG, hidden=4), small())]  # fmt: skip
    outcomes = run(tasks, jobs=2)
    bad, good = outcomes
    assert not bad.ok and isinstance(bad.error, TrainError)
    assert "training diverged" in str(bad.error)
    assert good.ok and good.error is None and good.result is not None
    assert good.result.metrics["iterations"] == 3 * good.result.metrics["iterations_per_epoch"]
    for o in outcomes:  # both ran in worker processes of this machine
        assert o.where["backend"] == "local" and o.where["pid"] != __import__("os").getpid()


def test_the_largest_model_starts_first_and_outcomes_keep_the_given_order(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    started: list[int] = []
    real = backends.train

    def train(cfg, data, progress=None):  # type: ignore[no-untyped-def]
        started.append(cfg.hidden)
        return real(cfg, data, progress)

    monkeypatch.setattr(backends, "train", train)
    tasks = [Task(f"H={h}", replace(CFG, hidden=h), small()) for h in (4, 8, 6)]
    outcomes = run(tasks, jobs=1)
    assert started == [8, 6, 4]
    assert [o.task.key for o in outcomes] == ["H=4", "H=8", "H=6"]
    assert [o.result.config.hidden for o in outcomes if o.result] == [4, 8, 6]


@pytest.fixture
def h6_fails(monkeypatch: pytest.MonkeyPatch) -> None:
    """Candidate H = 6 fails in this process (as a worker's error would come back)."""
    real = backends.train

    def train(cfg, data, progress=None):  # type: ignore[no-untyped-def]
        if cfg.hidden == 6:
            raise TrainError("training diverged: the loss is nan at iteration 2")
        return real(cfg, data, progress)

    monkeypatch.setattr(backends, "train", train)


def test_fit_chooses_among_the_others_and_records_the_failure(
    tmp_path: Path, h6_fails: None
) -> None:
    report = fit(small(), tmp_path / "m", CFG, hidden=(4, 6), baselines=False)
    assert [r.config.hidden for r in report.candidates] == [4]
    assert report.chosen.config.hidden == 4
    assert [(f.hidden, f.error) for f in report.failed] == [
        (6, "training diverged: the loss is nan at iteration 2")
    ]
    m = json.loads((tmp_path / "m" / "metrics.json").read_text())
    assert m["candidates"] == {"4": report.chosen.metrics["beta_rmse_deg"]}
    assert m["failed_candidates"]["6"]["error"].startswith("training diverged")
    assert m["ran_on"]["backend"] == "local" and m["ran_on"]["host"]
    assert (tmp_path / "m" / "candidates" / "h4" / "weights.pt").exists()
    assert not (tmp_path / "m" / "candidates" / "h6").exists()


def test_the_cli_shows_the_failure_saves_the_rest_and_exits_1(
    tmp_path: Path, h6_fails: None
) -> None:
    out = tmp_path / "m"
    result = CliRunner().invoke(
        app,
        [
            "train",
            str(small()),
            "--hidden",
            "4,6",
            "--jobs",
            "1",
            "--out",
            str(out),
            "--no-baselines",
            *FAST,
        ],
    )
    assert result.exit_code == 1
    assert isinstance(result.exception, TrainError)
    assert str(result.exception).startswith("1 of 2 candidates failed (H=6 on ")
    assert f"{out} holds the best of the others" in str(result.exception)
    assert "H=6 failed" in result.output and (out / "weights.pt").exists()


def test_every_candidate_failing_raises_the_first_error(tmp_path: Path) -> None:
    with pytest.raises(TrainError, match="training diverged"):
        fit(small(), tmp_path / "m", replace(CFG, lr=DIVERGES), hidden=(4, 6), jobs=1)
    assert not (tmp_path / "m").exists()


def test_ray_backend_without_ray_is_one_clear_error(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setitem(sys.modules, "ray", None)  # import ray raises ImportError
    with pytest.raises(
        TrainError, match=r"needs the ray package: pip install 'skinlearn\[cluster\]'"
    ):
        run([Task(4, CFG, small())], backend="ray")


def test_backend_options_are_checked() -> None:
    runner = CliRunner()
    result = runner.invoke(app, ["train", str(small()), "--backend", "slurm"])
    assert result.exit_code == 2 and "expected local or ray" in result.output
    result = runner.invoke(app, ["train", str(small()), "--address", "127.0.0.2:6379"])
    assert result.exit_code == 2 and "needs --backend ray" in result.output
    with pytest.raises(TrainError, match="for the ray backend only"):
        run([Task(4, CFG, small())], address="127.0.0.2:6379")


def test_an_address_where_no_head_listens_is_refused_at_once(tmp_path: Path) -> None:
    port = free_port("127.0.0.2")  # nothing listens there once the probe socket is closed
    t0 = time.monotonic()
    with pytest.raises(TrainError, match=f"--address 127.0.0.2:{port}: no Ray head answers"):
        run([Task(4, CFG, small())], backend="ray", address=f"127.0.0.2:{port}")
    assert time.monotonic() - t0 < 10
    with pytest.raises(TrainError, match="expected HOST:PORT"):
        run([Task(4, CFG, small())], backend="ray", address="127.0.0.2")


# -- the sweep grid: datasets × hidden sizes × learning rates × seeds --------------------------


def test_a_grid_on_the_pool_gives_each_candidate_as_trained_alone(tmp_path: Path) -> None:
    """The installed command: two datasets × H 4,6 × lr 2e-3,4e-3 × seeds 0-1 on a pool of 2;
    every candidate is the one trained alone in this process, bit for bit; the settings are
    the mean ± SD of their seeds; the chosen setting has the smallest mean β and the saved
    model is its best seed."""
    datasets = [small(), small("bi")]
    out = tmp_path / "models"
    proc = skinlearn("train", *datasets, "--hidden", "4,6", "--lr", "2e-3,4e-3", "--seed", "0-1",
                     "--out", out, "--no-baselines", "--jobs", "2", "--json", *FAST)  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    summary = json.loads(proc.stdout)
    assert summary["backend"] == "local" and summary["lost"] == {}
    assert [m["dataset"] for m in summary["models"]] == [str(d.resolve()) for d in datasets]
    for data, model in zip(datasets, summary["models"], strict=True):
        folder = out / data.resolve().name
        assert model["model"] == str(folder)
        assert model["grid"] == {"hidden": [4, 6], "lr": [2e-3, 4e-3], "seed": [0, 1]}
        cands = {c["name"]: c for c in model["candidates"]}
        assert sorted(cands) == sorted(
            f"{h}-lr{lr}-s{s}" for h in (4, 6) for lr in ("0.002", "0.004") for s in (0, 1)
        )
        for c in cands.values():  # all trained in worker processes
            assert c["ran_on"]["backend"] == "local" and c["ran_on"]["pid"] != os.getpid()
        # one candidate against the same training alone, here
        alone = train(replace(CFG, hidden=6, lr=4e-3, seed=1), data)
        saved = torch.load(folder / "candidates" / "h6-lr0.004-s1" / "weights.pt",
                           weights_only=True)  # fmt: skip
        assert saved.keys() == alone.model.state_dict().keys()
        assert all(torch.equal(saved[k], v) for k, v in alone.model.state_dict().items())
        assert cands["6-lr0.004-s1"]["beta_rmse_deg"] == alone.metrics["beta_rmse_deg"]
        # the settings: mean ± SD over the seeds
        means = {}
        for s in model["settings"]:
            betas = [cands[f"{s['hidden']}-lr{s['lr']:g}-s{seed}"]["beta_rmse_deg"]
                     for seed in (0, 1)]  # fmt: skip
            assert s["seeds"] == [0, 1] and s["failed_seeds"] == []
            assert s["beta_rmse_deg"]["mean"] == pytest.approx(statistics.fmean(betas), 1e-12)
            assert s["beta_rmse_deg"]["sd"] == pytest.approx(statistics.stdev(betas), 1e-12)
            assert s["beta_rmse_deg"]["n"] == 2
            means[(s["hidden"], s["lr"])] = statistics.fmean(betas)
        best = min(means, key=lambda k: (means[k], k))
        assert (model["chosen_hidden"], model["chosen_lr"]) == best
        seeds = {s: cands[f"{best[0]}-lr{best[1]:g}-s{s}"]["beta_rmse_deg"] for s in (0, 1)}
        assert model["chosen_seed"] == min(seeds, key=lambda s: (seeds[s], s))
        m = json.loads((folder / "metrics.json").read_text())
        assert m["beta_rmse_deg"] == seeds[model["chosen_seed"]]
        assert (m["chosen_hidden"], m["chosen_lr"], m["chosen_seed"]) == (
            *best, model["chosen_seed"])  # fmt: skip
        assert m["settings"] == model["settings"]


def test_one_seed_and_rate_choose_as_before(tmp_path: Path) -> None:
    """Without --seed/--lr lists the choice is the smallest β over the hidden sizes, and the
    names and folders are those of a hidden-size sweep."""
    report = fit(small(), tmp_path / "m", CFG, hidden=(4, 6), baselines=False, jobs=1)
    betas = {r.config.hidden: r.metrics["beta_rmse_deg"] for r in report.candidates}
    assert report.chosen.config.hidden == min(betas, key=lambda h: (betas[h], h))
    m = json.loads((tmp_path / "m" / "metrics.json").read_text())
    assert m["candidates"] == {str(h): b for h, b in betas.items()}
    assert sorted(p.name for p in (tmp_path / "m" / "candidates").iterdir()) == ["h4", "h6"]


@pytest.fixture
def h6_seed1_fails(monkeypatch: pytest.MonkeyPatch) -> None:
    real = backends.train

    def train(cfg, data, progress=None):  # type: ignore[no-untyped-def]
        if cfg.hidden == 6 and cfg.seed == 1:
            raise TrainError("training diverged: the loss is nan at iteration 2")
        return real(cfg, data, progress)

    monkeypatch.setattr(backends, "train", train)


def test_a_setting_that_lost_a_seed_is_reported_and_not_chosen(
    tmp_path: Path, h6_seed1_fails: None
) -> None:
    heard: list[tuple[str, str]] = []
    report = fit(small(), tmp_path / "m", CFG, hidden=(4, 6), seeds=(0, 1), baselines=False,
                 failed=lambda label, error: heard.append((label, error)))  # fmt: skip
    assert heard == [("H=6 s1", "training diverged: the loss is nan at iteration 2")]
    assert [(f.name, f.hidden, f.seed) for f in report.failed] == [("6-s1", 6, 1)]
    assert report.chosen.config.hidden == 4  # H=6 is incomplete
    h6 = next(s for s in report.settings if s.hidden == 6)
    assert [r.config.seed for r in h6.runs] == [0] and h6.to_dict()["failed_seeds"] == [1]
    m = json.loads((tmp_path / "m" / "metrics.json").read_text())
    assert list(m["failed_candidates"]) == ["6-s1"]
    assert (tmp_path / "m" / "candidates" / "h6-s0" / "weights.pt").exists()
    assert not (tmp_path / "m" / "candidates" / "h6-s1").exists()


def test_a_dataset_whose_every_candidate_fails_does_not_lose_the_others(
    tmp_path: Path,
) -> None:
    broken = tmp_path / "broken"
    broken.mkdir()
    for f in small().iterdir():
        (broken / f.name).write_bytes(f.read_bytes())
    (broken / "ticks.parquet").write_bytes(b"not parquet")
    out = tmp_path / "models"
    proc = skinlearn("train", broken, small(), "--hidden", "4", "--seed", "0,1", "--out", out,
                     "--no-baselines", "--jobs", "1", *FAST)  # fmt: skip
    assert proc.returncode == 1
    line = error_line(proc)
    assert line.startswith(f"error: {broken}: every candidate failed ({broken}/ticks.parquet: ")
    assert line.endswith(f"; saved {out / small().resolve().name}")
    assert f"{broken}: every candidate failed, nothing saved" in proc.stdout
    assert (out / small().resolve().name / "weights.pt").exists()
    assert not (out / "broken").exists()


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--seed", "4-2"], "expected 0 <= first <= last"),
        (["--seed", "x"], "expected seeds like 0, 0,1,2 or 0-4"),
        (["--seed", "0-99999"], "over 10000 seeds"),
        (["--lr", "0"], "need lr > 0"),
        (["--lr", "2e-3,nan"], "lr must be a finite number, got nan"),
        (["--lr", "1e-3,x"], "expected numbers like 2e-3"),
    ],
)
def test_grid_options_are_checked(args: list[str], message: str) -> None:
    result = CliRunner().invoke(app, ["train", str(small()), *args])
    assert result.exit_code == 2 and message in result.output


def test_grids_that_repeat_or_overlap_are_refused(tmp_path: Path) -> None:
    with pytest.raises(TrainError, match="hidden sizes repeat: 4, 4"):
        fit(small(), tmp_path / "m", CFG, hidden=(4, 4))
    with pytest.raises(TrainError, match="seeds 0 and 2 are closer than the ensemble's 3"):
        fit(small(), tmp_path / "m", replace(CFG, ensemble=3), seeds=(0, 2, 5))
    proc = skinlearn("train", small(), small(), "--jobs", "1", *FAST)
    assert proc.returncode == 1 and "the dataset is given twice" in error_line(proc)
    assert not (tmp_path / "m").exists()


def test_a_sweep_cut_short_keeps_the_candidates_that_finished(tmp_path: Path) -> None:
    """SIGTERM to the installed command while the second of three candidates trains: exit
    143, one line naming what was saved, the first candidate's folder complete, no choice."""
    out = tmp_path / "m"
    slow = ["--max-epochs", "400", "--val-every", "1", "--patience", "1000", "--batch", "4",
            "--window", "64"]  # fmt: skip
    proc = subprocess.Popen(
        [str(SKINLEARN), "train", str(small()), "--hidden", "4,6,8", "--jobs", "1",
         "--out", str(out), "--no-baselines", *slow],
        stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    first = out / "candidates" / "h8"  # the largest trains first
    deadline = time.monotonic() + 300
    while not (first / "metrics.json").exists() and proc.poll() is None:
        assert time.monotonic() < deadline, "no candidate finished in 300 s"
        time.sleep(0.05)
    time.sleep(0.5)  # metrics.json is the folder's last file; the sweep notes it right after
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 143, err
    lines = err.strip().splitlines()
    assert lines[-1].startswith("interrupted (SIGTERM): 1 of 3 candidates had finished"), err
    assert str(first) in lines[-1] and "no model was chosen" in lines[-1]
    assert "Traceback" not in err
    for name in ("weights.pt", "config.json", "normalisation.json", "metrics.json"):
        assert (first / name).exists(), name
    metrics = json.loads((first / "metrics.json").read_text())
    assert metrics["iterations"] > 0 and math.isfinite(metrics["beta_rmse_deg"])
    assert not (out / "metrics.json").exists()  # nothing chosen
    assert not (out / "candidates" / "h4").exists()

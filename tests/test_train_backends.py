"""The sweep backends without Ray: a failed candidate is reported and the others kept, where
each ran is recorded, and the ray backend's one-line errors (tests/test_train_ray.py runs
Ray itself)."""

import json
import sys
import time
from dataclasses import replace
from pathlib import Path

import pytest
from ray_cluster import free_port
from twin_data import small
from typer.testing import CliRunner

from skinlearn.cli import app
from skinlearn.train import TrainError, backends
from skinlearn.train.backends import Task, run
from skinlearn.train.config import TrainConfig
from skinlearn.train.sweep import fit

CFG = replace(TrainConfig(), max_epochs=3, val_every=1, batch=4, window=64)
FAST = ["--max-epochs", "3", "--val-every", "1", "--batch", "4", "--window", "64"]
DIVERGES = 1e30  # a learning rate whose loss is NaN by the second iteration


def test_a_failed_task_does_not_stop_the_others_in_the_pool() -> None:
    tasks = [Task("bad", replace(CFG, hidden=4, lr=DIVERGES)), Task("good", replace(CFG, hidden=4))]
    outcomes = run(tasks, small(), jobs=2)
    bad, good = outcomes
    assert not bad.ok and isinstance(bad.error, TrainError)
    assert "training diverged" in str(bad.error)
    assert good.ok and good.error is None and good.result is not None
    assert good.result.metrics["iterations"] == 3 * good.result.metrics["iterations_per_epoch"]
    for o in outcomes:  # both ran in worker processes of this machine
        assert o.where["backend"] == "local" and o.where["pid"] != __import__("os").getpid()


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
        run([Task(4, CFG)], small(), backend="ray")


def test_backend_options_are_checked() -> None:
    runner = CliRunner()
    result = runner.invoke(app, ["train", str(small()), "--backend", "slurm"])
    assert result.exit_code == 2 and "expected local or ray" in result.output
    result = runner.invoke(app, ["train", str(small()), "--address", "127.0.0.2:6379"])
    assert result.exit_code == 2 and "needs --backend ray" in result.output
    with pytest.raises(TrainError, match="for the ray backend only"):
        run([Task(4, CFG)], small(), address="127.0.0.2:6379")


def test_an_address_where_no_head_listens_is_refused_at_once(tmp_path: Path) -> None:
    port = free_port("127.0.0.2")  # nothing listens there once the probe socket is closed
    t0 = time.monotonic()
    with pytest.raises(TrainError, match=f"--address 127.0.0.2:{port}: no Ray head answers"):
        run([Task(4, CFG)], small(), backend="ray", address=f"127.0.0.2:{port}")
    assert time.monotonic() - t0 < 10
    with pytest.raises(TrainError, match="expected HOST:PORT"):
        run([Task(4, CFG)], small(), backend="ray", address="127.0.0.2")

"""``skinlearn train --backend ray``: candidates as Ray tasks, on a local Ray (CI: `make
test-cluster`) and on two ``ray start`` nodes of this machine (slow). Every Ray here stays on
loopback (tests/ray_cluster.py), without dashboard or usage statistics."""

import json
import os
import subprocess
import time
from dataclasses import replace
from importlib.util import find_spec
from pathlib import Path

import pytest
import torch
from installed_cli import SKINLEARN, skinlearn
from ray_cluster import QUIET, LoopbackCluster, descendants, have_ss, non_loopback
from twin_data import small

from skinlearn.train import TrainError
from skinlearn.train.backends import Task, run
from skinlearn.train.config import TrainConfig
from skinlearn.train.loop import Status
from skinlearn.train.sweep import FitReport, fit, sweep

# not importorskip: importing ray here would come before the backend keeps a local Ray on
# 127.0.0.1 (skinlearn/train/backends.py)
pytestmark = [
    pytest.mark.cluster,
    pytest.mark.skipif(find_spec("ray") is None, reason="needs the skinlearn[cluster] extra"),
]

CFG = replace(TrainConfig(), max_epochs=3, val_every=1, batch=4, window=64)
FAST = ["--max-epochs", "3", "--val-every", "1", "--batch", "4", "--window", "64"]


@pytest.fixture(autouse=True)
def quiet_ray(monkeypatch: pytest.MonkeyPatch) -> None:
    for k, v in QUIET.items():
        monkeypatch.setenv(k, v)


def weights(folder: Path) -> dict[str, torch.Tensor]:
    return torch.load(folder / "weights.pt", weights_only=True)


def assert_same_models(a: Path, b: Path, names: list[str], data: Path | None = None) -> None:
    """The model folders ``a`` and ``b`` hold the same candidates (``candidates/h<name>``),
    bit for bit, and the same choice."""
    for name in names:
        wa, wb = weights(a / "candidates" / f"h{name}"), weights(b / "candidates" / f"h{name}")
        assert wa.keys() == wb.keys()
        for k in wa:
            assert torch.equal(wa[k], wb[k]), (name, k)
    ma = json.loads((a / "metrics.json").read_text())
    mb = json.loads((b / "metrics.json").read_text())
    for k in ("candidates", "chosen_hidden", "chosen_seed", "settings", "beta_rmse_deg",
              "test_rmse_deg", "iterations"):  # fmt: skip
        assert ma[k] == mb[k], k
    assert ma["dataset"] == mb["dataset"] == str((data or small()).resolve())


def test_local_ray_gives_the_pool_results_for_a_grid_and_says_where(tmp_path: Path) -> None:
    """The installed command on a local Ray (2 CPUs): two datasets × H 4,6 × seeds 0,1 are the
    local pool's candidates bit for bit, with the same choice; one Ray for the whole grid,
    and metrics.json names the node each candidate ran on."""
    datasets = [small(), small("bi")]
    names = [f"{h}-s{s}" for h in (4, 6) for s in (0, 1)]
    ref = sweep(datasets, [tmp_path / "local" / d.name for d in datasets], CFG, hidden=(4, 6),
                seeds=(0, 1), baselines=False, jobs=2)  # fmt: skip
    assert not ref.lost
    out = tmp_path / "ray"
    proc = skinlearn("train", *datasets, "--hidden", "4,6", "--seed", "0,1", "--out", out,
                     "--no-baselines", "--backend", "ray", "--jobs", "2", "--json",
                     *FAST)  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    summary = json.loads(proc.stdout)
    assert summary["backend"] == "ray" and summary["lost"] == {}
    nodes = set()
    for data, model in zip(datasets, summary["models"], strict=True):
        assert model["failed"] == []
        assert_same_models(tmp_path / "local" / data.name, out / data.name, names, data)
        for name, c in zip(names, model["candidates"], strict=True):
            where = json.loads((out / data.name / "candidates" / f"h{name}" / "metrics.json")
                               .read_text())["ran_on"]  # fmt: skip
            assert c["name"] == name and c["ran_on"] == where
            assert where["backend"] == "ray" and where["node_ip"] == "127.0.0.1"
            assert len(where["node_id"]) == 56 and where["pid"] != os.getpid()
            nodes.add(where["node_id"])
    assert len(nodes) == 1  # one local node, started once for both datasets


def test_local_ray_shows_progress_and_stays_on_loopback(tmp_path: Path) -> None:
    """Progress arrives while the candidates train (the last report of each says done), and
    every socket of the Ray started here is bound to 127.0.0.1."""
    seen: dict[str, list[Status]] = {}
    leaks: list[object] = []

    def progress(label: str, s: Status) -> None:
        if not seen and have_ss():
            leaks.extend(non_loopback(descendants([os.getpid()]), wildcard_ok=False))
        seen.setdefault(label, []).append(s)

    slow = replace(CFG, max_epochs=12)
    report = fit(small(), tmp_path / "m", slow, hidden=(4, 6), baselines=False, jobs=2,
                 backend="ray", progress=progress)  # fmt: skip
    assert leaks == []
    assert sorted(seen) == ["H=4", "H=6"]  # one label per candidate
    for key, statuses in seen.items():
        h = int(key.removeprefix("H="))
        assert len(statuses) >= 2  # reports during training, not only the final one
        assert statuses[-1].done and not any(s.done for s in statuses[:-1])
        iterations = report.candidates[(4, 6).index(h)].metrics["iterations"]
        assert statuses[-1].iteration == iterations
        assert all(s.iteration <= iterations for s in statuses)


def test_a_failed_ray_task_is_reported_and_the_others_kept() -> None:
    tasks = [Task(4, replace(CFG, hidden=4, lr=1e30), small()),
             Task(6, replace(CFG, hidden=6), small())]  # fmt: skip
    heard: list[object] = []
    bad, good = run(tasks, backend="ray", jobs=2, finished=heard.append)
    assert sorted(heard, key=lambda o: o.task.key) == [bad, good]  # type: ignore[attr-defined]
    assert isinstance(bad.error, TrainError) and "training diverged" in str(bad.error)
    assert bad.where["backend"] == "ray" and bad.where["node_id"]
    assert good.ok and good.result is not None
    assert good.result.metrics["dataset"] == str(small().resolve())  # not the node's copy


def test_a_dataset_error_on_a_worker_names_the_original_folder(tmp_path: Path) -> None:
    """The workers train from a copy of the dataset; an error names the user's folder."""
    broken = tmp_path / "broken"
    broken.mkdir()
    for f in small().iterdir():
        (broken / f.name).write_bytes(f.read_bytes())
    (broken / "ticks.parquet").write_bytes(b"not parquet")
    with pytest.raises(Exception, match=f"{broken}/ticks.parquet: not a readable Parquet"):
        fit(broken, tmp_path / "m", CFG, hidden=(4,), backend="ray", jobs=1)


# -- two nodes ---------------------------------------------------------------------------------


@pytest.fixture
def two_nodes() -> object:
    cluster = LoopbackCluster(workers=1, cpus=1)
    try:
        yield cluster
    finally:
        cluster.stop()


@pytest.mark.slow
def test_two_nodes_share_the_sweep_and_match_the_local_run(tmp_path: Path, two_nodes) -> None:  # type: ignore[no-untyped-def]
    """A head and a worker (separate ``ray start`` processes, one CPU each): the candidates
    spread over both nodes, the results are the local pool's bit for bit, and no connection
    leaves loopback while they train."""
    hidden, seeds = [4, 6], [0, 1]
    names = [f"{h}-s{s}" for h in hidden for s in seeds]
    cfg = replace(CFG, max_epochs=8)
    args = ["--max-epochs", "8", *FAST[2:]]
    t0 = time.perf_counter()
    ref: FitReport = fit(small(), tmp_path / "local", cfg, hidden=hidden, seeds=seeds,
                         baselines=False, jobs=2)  # fmt: skip
    local_s = time.perf_counter() - t0
    out = tmp_path / "cluster"
    cmd = [str(SKINLEARN), "train", str(small()), "--hidden", "4,6", "--seed", "0-1",
           "--out", str(out), "--no-baselines", "--backend", "ray",
           "--address", two_nodes.address, "--json", *args]  # fmt: skip
    t0 = time.perf_counter()
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env={**os.environ, **QUIET})  # fmt: skip
    leaks: set[object] = set()
    while proc.poll() is None:
        if have_ss():
            pids = two_nodes.pids | descendants([proc.pid])
            leaks.update(non_loopback(pids, wildcard_ok=True))
        time.sleep(0.5)
    stdout, stderr = proc.communicate()
    cluster_s = time.perf_counter() - t0
    assert proc.returncode == 0, stderr
    assert leaks == set()
    assert_same_models(ref.out, out, names)
    placed = {}
    for name in names:
        m = json.loads((out / "candidates" / f"h{name}" / "metrics.json").read_text())
        placed[name] = (m["ran_on"]["node_id"], m["ran_on"]["node_ip"])
    assert {ip for _, ip in placed.values()} == {"127.0.0.2", "127.0.0.3"}
    assert len({node for node, _ in placed.values()}) == 2
    summary = json.loads(stdout)
    print(f"\ntwo nodes: {len(names)} candidates in {cluster_s:.1f} s (local pool, 2 "
          f"processes: {local_s:.1f} s); placement "
          + ", ".join(f"{n} → {ip} {node[:8]}" for n, (node, ip) in placed.items())
          + f"; β {summary['candidates'][0]['beta_rmse_deg']:.4f}° (H=4 s0) on both")  # fmt: skip

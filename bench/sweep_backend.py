"""Sweep backends: the same hidden-size sweep on the local process pool and on Ray, one run.

Both train the same candidates with the same seeds and as many at once (``--jobs``, 0: one per
CPU), with a progress callback as ``skinlearn train`` has (on Ray that starts the progress
actor); Ray is started here as ``skinlearn train --backend ray`` starts it (bound to 127.0.0.1,
no dashboard, no usage statistics) and its start and stop are inside its wall time.

The backends alternate ``local, ray, ray, local`` (``--rounds`` times), so that a machine
whose speed drifts (other jobs starting or ending) weighs on both alike; each run prints its
wall time, the load average around it and when its first progress report arrived (the
start-up: processes, imports, Ray). At the end: the mean wall time of each backend, Ray's
overhead over the pool (goal, issue 17: ≤ 10 % for a 5-candidate sweep), the same at equal
machine speed (wall time per second of training inside the candidates), and whether every
run trained the same candidates (β, iterations) and chose the same model.

    .venv/bin/python bench/sweep_backend.py --max-epochs 100     # paper-scale uni, H = 10…50
    .venv/bin/python bench/sweep_backend.py --data data/NAME --hidden 20,30 --rounds 2
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path

from skinlearn.train.backends import usable_cpus
from skinlearn.train.config import TrainConfig
from skinlearn.train.loop import Status
from skinlearn.train.sweep import FitReport, fit

ORDER = ("local", "ray", "ray", "local")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--data", type=Path, default=None, help="dataset (default: paper-scale uni)")
    ap.add_argument("--hidden", default="10,20,30,40,50", help="the sweep's hidden sizes")
    ap.add_argument("--jobs", type=int, default=0, help="candidates at once (0: one per CPU)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--max-epochs", type=int, default=None, help="limit (default: the config's)")
    ap.add_argument("--rounds", type=int, default=1, help="times to run local, ray, ray, local")
    args = ap.parse_args()
    if not 1 <= args.rounds <= 10:
        raise SystemExit("--rounds: expected 1 … 10")
    os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")
    data = args.data
    if data is None:
        sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
        from twin_data import paper_uni

        data = paper_uni()
    hidden = [int(h) for h in args.hidden.split(",")]
    cfg = replace(TrainConfig(), seed=args.seed)
    if args.max_epochs is not None:
        cfg = replace(cfg, max_epochs=args.max_epochs)
    jobs = min(len(hidden), args.jobs or usable_cpus())
    print(f"dataset {data}; H = {hidden}; {jobs} at once; seed {args.seed}; "
          f"max_epochs {cfg.max_epochs}; order {', '.join(ORDER)} × {args.rounds}")  # fmt: skip

    reports: list[tuple[str, FitReport]] = []
    wall: dict[str, list[float]] = {"local": [], "ray": []}
    work: dict[str, list[float]] = {"local": [], "ray": []}  # s of training in the candidates
    with tempfile.TemporaryDirectory() as tmp:
        for i, backend in enumerate(ORDER * args.rounds):
            first: list[float] = []

            def progress(label: str, s: Status, first: list[float] = first) -> None:
                if not first:
                    first.append(time.perf_counter())

            load0 = os.getloadavg()[0]
            t0 = time.perf_counter()
            report = fit(data, Path(tmp) / f"{i}-{backend}", cfg, hidden, progress=progress,
                         baselines=False, jobs=jobs, backend=backend)  # type: ignore[arg-type]  # fmt: skip
            w = time.perf_counter() - t0
            train_s = sum(r.metrics["train_wall_s"] for r in report.candidates)
            wall[backend].append(w)
            work[backend].append(train_s)
            reports.append((backend, report))
            start = first[0] - t0 if first else float("nan")
            print(f"{backend:6}: {w:7.1f} s wall, {train_s:7.1f} s of training in the "
                  f"candidates, first progress after {start:5.1f} s; load average "
                  f"{load0:.1f} → {os.getloadavg()[0]:.1f}")  # fmt: skip

    ref = reports[0][1]
    same = all(
        r.chosen.config.hidden == ref.chosen.config.hidden
        and [(c.metrics["beta_rmse_deg"], c.metrics["iterations"]) for c in r.candidates]
        == [(c.metrics["beta_rmse_deg"], c.metrics["iterations"]) for c in ref.candidates]
        for _, r in reports
    )
    ray = next(r for b, r in reports if b == "ray")
    print()
    print(f"{'H':>4}{'β local °':>12}{'β ray °':>12}{'iterations':>12}  ray node")
    for a, b in zip(ref.candidates, ray.candidates, strict=True):
        node = b.metrics["ran_on"]
        print(f"{a.config.hidden:4d}{a.metrics['beta_rmse_deg']:12.4f}"
              f"{b.metrics['beta_rmse_deg']:12.4f}{a.metrics['iterations']:12d}  "
              f"{node['node_id'][:8]} ({node['node_ip']})")  # fmt: skip
    print()
    print(f"identical candidates and choice in all {len(reports)} runs: {same}")
    mean = {b: statistics.fmean(v) for b, v in wall.items()}
    overhead = 100 * (mean["ray"] / mean["local"] - 1)
    ratio = mean["ray"] / mean["local"]
    print(f"mean wall time: local {mean['local']:.1f} s, ray {mean['ray']:.1f} s; ray / local "
          f"{ratio:.3f}; Ray's overhead {overhead:+.1f} %  (goal ≤ 10 %)")  # fmt: skip
    # a machine shared with other jobs changes speed from run to run: the wall time per second
    # of training inside the candidates compares the backends at the speed each saw
    per = {b: sum(wall[b]) / sum(work[b]) for b in wall}
    equal = 100 * (per["ray"] / per["local"] - 1)
    print(f"wall s per s of training: local {per['local']:.3f}, ray {per['ray']:.3f}; Ray's "
          f"overhead at equal machine speed {equal:+.1f} %")  # fmt: skip


if __name__ == "__main__":
    main()

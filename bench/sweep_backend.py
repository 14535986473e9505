"""Sweep backends: the same hidden-size sweep on the local process pool and on Ray, one run.

Both train the same candidates with the same seeds and as many at once (``--jobs``, 0: one per
CPU); Ray is started here as ``skinlearn train --backend ray`` starts it (bound to 127.0.0.1,
no dashboard, no usage statistics) and its start and stop are inside its wall time. Prints each
backend's wall time, Ray's overhead over the pool (goal, issue 17: ≤ 10 % for a 5-candidate
sweep) and checks that both chose the same model with the same β RMSE for every candidate.

    .venv/bin/python bench/sweep_backend.py                    # paper-scale uni, H = 10…50
    .venv/bin/python bench/sweep_backend.py --data data/NAME --hidden 20,30
    .venv/bin/python bench/sweep_backend.py --order ray,local  # Ray first
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path

from skinlearn.train.backends import usable_cpus
from skinlearn.train.config import TrainConfig
from skinlearn.train.sweep import FitReport, fit


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--data", type=Path, default=None, help="dataset (default: paper-scale uni)")
    ap.add_argument("--hidden", default="10,20,30,40,50", help="the sweep's hidden sizes")
    ap.add_argument("--jobs", type=int, default=0, help="candidates at once (0: one per CPU)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--max-epochs", type=int, default=None, help="limit (default: the config's)")
    ap.add_argument("--order", default="local,ray", help="which backend runs first")
    args = ap.parse_args()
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
    order = args.order.split(",")
    if sorted(order) != ["local", "ray"]:
        raise SystemExit("--order: expected local,ray or ray,local")
    print(f"dataset {data}; H = {hidden}; {jobs} at once; seed {args.seed}")

    reports: dict[str, FitReport] = {}
    wall: dict[str, float] = {}
    work: dict[str, float] = {}  # seconds of training inside the candidates
    with tempfile.TemporaryDirectory() as tmp:
        for backend in order:
            t0 = time.perf_counter()
            reports[backend] = fit(data, Path(tmp) / backend, cfg, hidden, baselines=False,
                                   jobs=jobs, backend=backend)  # type: ignore[arg-type]  # fmt: skip
            wall[backend] = time.perf_counter() - t0
            work[backend] = train_s = sum(
                r.metrics["train_wall_s"] for r in reports[backend].candidates
            )
            print(f"{backend:6}: {wall[backend]:7.1f} s wall, {train_s:7.1f} s of training "
                  f"in the candidates")  # fmt: skip

    local, ray = reports["local"], reports["ray"]
    same = all(
        a.metrics["beta_rmse_deg"] == b.metrics["beta_rmse_deg"]
        and a.metrics["iterations"] == b.metrics["iterations"]
        for a, b in zip(local.candidates, ray.candidates, strict=True)
    )
    print()
    print(f"{'H':>4}{'β local °':>12}{'β ray °':>12}{'iterations':>12}  ray node")
    for a, b in zip(local.candidates, ray.candidates, strict=True):
        node = b.metrics["ran_on"]
        print(f"{a.config.hidden:4d}{a.metrics['beta_rmse_deg']:12.4f}"
              f"{b.metrics['beta_rmse_deg']:12.4f}{a.metrics['iterations']:12d}  "
              f"{node['node_id'][:8]} ({node['node_ip']})")  # fmt: skip
    print()
    same = same and local.chosen.config.hidden == ray.chosen.config.hidden
    overhead = 100 * (wall["ray"] / wall["local"] - 1)
    print(f"identical candidates and choice: {same}")
    print(f"wall time ray / local: {wall['ray'] / wall['local']:.3f}; Ray's overhead "
          f"{overhead:+.1f} %  (goal ≤ 10 %)")  # fmt: skip
    # a machine shared with other jobs can change speed between the two halves: the wall time
    # per second of training inside the candidates compares the backends at the speed each saw
    per = {b: wall[b] / work[b] for b in wall}
    equal = 100 * (per["ray"] / per["local"] - 1)
    print(f"wall s per s of training: local {per['local']:.3f}, ray {per['ray']:.3f}; Ray's "
          f"overhead at equal machine speed {equal:+.1f} %")  # fmt: skip


if __name__ == "__main__":
    main()

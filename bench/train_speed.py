"""Training speed: the windowed (TBPTT) trainer against MATLAB-style full-sequence training.

One run, same dataset, same network, same seed:

1. ``tbptt`` with the default options, to its early stop; its chosen (best-α) model's β RMSE
   is the target (times ``1 + --slack``, since α and β are noisy by a few per cent);
2. ``matlab`` (whole sequences padded to the longest, one iteration per epoch; otherwise the
   same options, without weight averaging), validated often, until its β RMSE reaches the
   target or ``--budget`` seconds pass.

Both report training throughput (loss samples per second) and the training wall time at which
β first reached the target (β scoring time is excluded from both clocks). Goals (issue 6), on
the paper-scale uni set: the windowed trainer stops early within 90 s, and reaches the target
in ≥ 5× less wall time than MATLAB mode.

    .venv/bin/python bench/train_speed.py              # paper-scale uni twin dataset
    .venv/bin/python bench/train_speed.py --data data/NAME
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path

from skinlearn.train.config import TrainConfig
from skinlearn.train.data import blocks, load
from skinlearn.train.loop import Validation, train
from skinlearn.train.model import CurvatureLSTM
from skinlearn.train.score import predict, rmse_deg, torch_settings

Trace = list[tuple[float, int, float]]  # (train wall s, iteration, β RMSE)


def beta_tracker(
    data: Path, target: float | None, budget_s: float
) -> tuple[Callable[[CurvatureLSTM, Validation], bool], Trace]:
    """An on_validate callback that scores β and stops once β ≤ target or the budget ends."""
    table, manifest = load(data)
    beta = blocks(table, tuple(manifest.features), "beta", context=True)
    trace: Trace = []

    def on_validate(model: CurvatureLSTM, v: Validation) -> bool:
        b = rmse_deg(beta, predict(model, beta))
        model.train()
        trace.append((v.wall_s, v.iteration, b))
        return (target is not None and b <= target) or v.wall_s > budget_s

    return on_validate, trace


def lstm_kernel_us(batch: int, steps: int, features: int, hidden: int, threads: int) -> float:
    """This host's torch LSTM, forward and backward, in µs per sample-step at one batch shape:
    what both trainers spend most of their time in, so a change of host shows here first."""
    import torch

    with torch_settings(threads, deterministic=True):
        lstm = torch.nn.LSTM(features, hidden, batch_first=True)
        x = torch.randn(batch, steps, features)
        reps = max(2, 200_000 // (batch * steps))
        best = math.inf
        for _ in range(3):
            t0 = time.perf_counter()
            for _ in range(reps):
                lstm(x)[0].sum().backward()
            best = min(best, (time.perf_counter() - t0) / reps)
        return 1e6 * best / (batch * steps)


def first_reaching(trace: Trace, target: float) -> tuple[float, int]:
    for wall, it, b in trace:
        if b <= target:
            return wall, it
    return math.inf, -1


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--data", type=Path, default=None, help="dataset (default: paper-scale uni)")
    ap.add_argument("--hidden", type=int, default=30)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--slack", type=float, default=0.05, help="target = β_tbptt × (1 + slack)")
    ap.add_argument("--budget", type=float, default=1200.0, help="MATLAB-mode limit, s")
    ap.add_argument("--matlab-val-every", type=int, default=10, help="iterations (= epochs)")
    args = ap.parse_args()
    data = args.data
    if data is None:
        sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
        from twin_data import paper_uni

        data = paper_uni()

    base = replace(TrainConfig(), hidden=args.hidden, seed=args.seed)
    print(f"dataset {data}; H = {args.hidden}; seed {args.seed}")
    table, manifest = load(data)
    features = len(manifest.features)
    train_blocks = blocks(table, tuple(manifest.features), "train")
    whole_batch, longest = len(train_blocks), max(len(b) for b in train_blocks)
    k_win = lstm_kernel_us(base.batch, base.window, features, base.hidden, base.threads)
    k_mat = lstm_kernel_us(whole_batch, longest, features, base.hidden, base.threads)
    print(
        f"this host's LSTM kernel, forward + backward, µs per sample-step: {k_win:.2f} at "
        f"{base.batch} × {base.window} (tbptt), {k_mat:.2f} at {whole_batch} × {longest} "
        f"(matlab): {k_mat / k_win:.2f}×"
    )

    t0 = time.perf_counter()
    cb, w_trace = beta_tracker(data, None, math.inf)
    win = train(base, data, on_validate=cb)
    wm = win.metrics
    target = wm["beta_rmse_deg"] * (1 + args.slack)
    print(
        f"tbptt : {wm['iterations']} iterations, {wm['epochs']} epochs, stopped "
        f"({wm['stopped']}) in {wm['train_wall_s']:.1f} s; β {wm['beta_rmse_deg']:.3f}° "
        f"→ target {target:.3f}°  [{time.perf_counter() - t0:.0f} s with scoring]"
        + ("; goal (issue 6): stopped within 90 s" if args.data is None else "")
    )

    # the same options, except no weight averaging: its horizon of ~200 iterations is 200
    # epochs here, and a full-batch step has no mini-batch noise to average out
    mcfg = replace(
        base,
        mode="matlab",
        ema=0.0,
        val_every=args.matlab_val_every,
        patience=10**6,
        max_epochs=10**7,
    )
    t0 = time.perf_counter()
    cb, m_trace = beta_tracker(data, target, args.budget)
    mat = train(mcfg, data, on_validate=cb)
    mm = mat.metrics
    print(
        f"matlab: {mm['iterations']} iterations in {mm['train_wall_s']:.1f} s; "
        f"best β on the way {min(b for _, _, b in m_trace):.3f}°  "
        f"[{time.perf_counter() - t0:.0f} s with scoring]"
    )

    w_time, w_it = first_reaching(w_trace, target)
    m_time, m_it = first_reaching(m_trace, target)
    print()
    print(f"{'':8}{'samples/s':>12}{'s to target β':>16}{'iterations':>12}")
    print(f"{'tbptt':8}{wm['samples_per_s']:12,.0f}{w_time:16.1f}{w_it:12d}")
    m_time_text = f"{m_time:.1f}" if math.isfinite(m_time) else f"> {mm['train_wall_s']:.0f}"
    print(f"{'matlab':8}{mm['samples_per_s']:12,.0f}{m_time_text:>16}{m_it:12d}")

    # the whole race: when each trainer first reached a ladder of β levels down to the target
    print()
    print(f"{'β ≤':>8}{'tbptt s':>10}{'matlab s':>10}{'ratio':>8}")
    for level in (4.0, 2.0, 1.5, 1.25, 1.1, 1.0):
        b = target * level
        tw, _ = first_reaching(w_trace, b)
        tm, _ = first_reaching(m_trace, b)
        ratio_text = f"{tm / tw:.1f}×" if math.isfinite(tm) and math.isfinite(tw) else "—"
        tm_text = f"{tm:.1f}" if math.isfinite(tm) else "never"
        print(f"{b:7.3f}°{tw:10.1f}{tm_text:>10}{ratio_text:>8}")
    print()
    print(f"throughput ratio tbptt/matlab: {wm['samples_per_s'] / mm['samples_per_s']:.1f}×")
    ratio = m_time / w_time if math.isfinite(m_time) else mm["train_wall_s"] / w_time
    bound = "" if math.isfinite(m_time) else " (at least: MATLAB mode never reached it)"
    print(f"wall-time ratio to β ≤ {target:.3f}°: {ratio:.2f}×{bound}  (goal ≥ 5×)")


if __name__ == "__main__":
    main()

"""A trained model's figures as a Markdown table for reports: the rows of each split, the two
baselines, every hidden size's ensemble members (one seed each) and their mean, the choice and
how far it is from the best candidate on test, and σ̂'s ±2σ̂ coverage. Read from the folders
``skinlearn train`` wrote (``metrics.json`` at the top and in ``candidates/hH/``): nothing is
recomputed, so a report that includes it says which folders it read.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

from skinlearn.train import TrainError
from skinlearn.train.artifacts import load_metrics


def _f(x: float | None, digits: int = 3) -> str:
    return "—" if x is None or not math.isfinite(x) else f"{x:.{digits}f}"


def candidates(folder: Path) -> dict[int, dict[str, Any]]:
    """Every hidden size's metrics (the chosen model's alone when there was one size)."""
    top = load_metrics(folder)
    sub = folder / "candidates"
    if not sub.is_dir():
        return {int(top["chosen_hidden"]): top}
    return {int(p.name[1:]): load_metrics(p) for p in sorted(sub.iterdir()) if p.name[:1] == "h"}


def seeds_test(m: dict[str, Any]) -> list[float]:
    """The test RMSE of each member (one per seed), or the single model's."""
    return [float(e["test_rmse_deg"]) for e in m.get("members", [])] or [float(m["test_rmse_deg"])]


def model_table(folders: list[Path], names: list[str] | None = None) -> list[str]:
    """Markdown lines: one row per model folder (test RMSE in degrees), then one per hidden
    size of each. A folder without a test split is refused by name."""
    names = names or [f.name for f in folders]
    head = [
        "| dataset | rows train / α / β / test | static polynomial | lagged ridge | H chosen "
        "(on) | chosen: test | its seeds | seed mean vs best baseline | worst seed | "
        "best candidate's test | chosen vs best | ±2σ̂ coverage, test |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    rows: list[str] = []
    detail: list[str] = []
    for folder, name in zip(folders, names, strict=True):
        top = load_metrics(folder)
        if top.get("test_rmse_deg") is None:
            raise TrainError(f"{folder / 'metrics.json'}: the model has no test split to report")
        cands = candidates(folder)
        base = top.get("baselines", {})
        best_base = min((b["test_rmse_deg"] for b in base.values()), default=math.nan)
        seeds = seeds_test(top)
        mean = sum(seeds) / len(seeds)
        best_h = min(cands, key=lambda h: cands[h]["test_rmse_deg"])
        best_test = float(cands[best_h]["test_rmse_deg"])
        chosen_test = float(top["test_rmse_deg"])
        r = top["rows"]
        cover = top.get("sigma_coverage_2", {}).get("test")
        static = base.get("static polynomial", {})
        narx = base.get("lagged ridge (NARX)", {})
        on = {"beta_rmse_deg": "β", "alpha_beta_rmse_deg": "α+β"}.get(
            str(top.get("chosen_on", "beta_rmse_deg")), "β"
        )
        rows.append(
            f"| {name} | {r['train']:,} / {r['alpha']:,} / {r['beta']:,} / {r['test']:,} | "
            f"{_f(static.get('test_rmse_deg'))} ({static.get('setting', '—')}) | "
            f"{_f(narx.get('test_rmse_deg'))} ({narx.get('setting', '—').split(',')[0]}) | "
            f"{top['chosen_hidden']} ({on}) | "
            f"**{_f(chosen_test)}** ({top.get('ensemble', 1)} member(s)) | "
            f"{', '.join(_f(s) for s in seeds)} | {_f(mean)} "
            f"({100 * (mean / best_base - 1):+.1f} %) | "
            f"{_f(max(seeds))} ({100 * (max(seeds) / best_base - 1):+.1f} %) | "
            f"{_f(best_test)} (H = {best_h}) | {100 * (chosen_test / best_test - 1):+.1f} % | "
            f"{'—' if cover is None else f'{100 * cover:.1f} %'} |"
        )
        for h, m in sorted(cands.items()):
            s = seeds_test(m)
            detail.append(
                f"| {name} | {h} | {_f(m['alpha_rmse_deg'])} | {_f(m['beta_rmse_deg'])} | "
                f"{_f(m.get('alpha_beta_rmse_deg'))} | {_f(m['test_rmse_deg'])} | "
                f"{', '.join(_f(x) for x in s)} | {_f(sum(s) / len(s))} |"
            )
    return [
        *head,
        *rows,
        "",
        "| dataset | H | α | β | α+β pooled | test | each seed's test | seed mean |",
        "|---|---|---|---|---|---|---|---|",
        *detail,
    ]

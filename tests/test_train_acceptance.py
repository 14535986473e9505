"""Issue 6's acceptance figures on the paper-scale twin datasets (slow: minutes).

    .venv/bin/pytest -m slow tests/test_train_acceptance.py -s

The wall time (issue 6: ≤ 90 s) is a timing goal, so it lives in ``bench/train_speed.py``,
which prints it; here it is only printed, with the CPU time beside it.
"""

from pathlib import Path

import pytest
from twin_data import paper_bi, paper_uni

from skinlearn.train.config import TrainConfig
from skinlearn.train.sweep import FitReport, fit

pytestmark = pytest.mark.slow


def report(name: str, r: FitReport) -> str:
    m = r.chosen.metrics
    base = {b.name: b.test_rmse_deg for b in r.baselines}
    return (
        f"{name}: test {m['test_rmse_deg']:.3f}° (α {m['alpha_rmse_deg']:.3f}, β "
        f"{m['beta_rmse_deg']:.3f}), {m['iterations']} iterations / {m['epochs']} epochs, "
        f"{m['train_wall_s']:.1f} s wall, {m['train_cpu_s']:.1f} s CPU; baselines {base}"
    )


def test_uni_h30_paper_scale(tmp_path: Path) -> None:
    r = fit(paper_uni(), tmp_path / "uni", TrainConfig(hidden=30))
    print(report("uni", r))
    m = r.chosen.metrics
    assert m["stopped"] == "early_stop"
    assert m["test_rmse_deg"] <= 0.86
    better = min(b.test_rmse_deg for b in r.baselines if b.test_rmse_deg is not None)
    assert m["test_rmse_deg"] <= 0.7 * better


def test_bi_h30_paper_scale(tmp_path: Path) -> None:
    r = fit(paper_bi(), tmp_path / "bi", TrainConfig(hidden=30))
    print(report("bi", r))
    assert r.chosen.metrics["test_rmse_deg"] <= 1.95

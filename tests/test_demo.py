"""make demo's pipeline, small (QUICK=1): every stage runs and the report carries its numbers."""

import json
import re
from pathlib import Path

import pytest
from mcap.reader import make_reader

from skinlearn.demo import run_demo

pytestmark = pytest.mark.slow


def test_quick_demo_report(tmp_path: Path) -> None:
    report = run_demo(tmp_path / "demo", quick=True, say=lambda m: None)
    text = report.read_text()
    for section in ("## Datasets", "## Estimation", "## Calibration", "## Tracking"):
        assert section in text
    assert "| uni-low | 4.35° |" in text and "—°" not in text
    figures = re.findall(r"!\[[^\]]*\]\(([^)]+)\)", text)
    assert len(figures) >= 16  # datasets, predictions, calibration, 4 × (tracking, error, Θ̂)
    for png in figures:
        data = (tmp_path / "demo" / png).read_bytes()
        assert data[:4] == b"\x89PNG" and len(data) > 10_000, png

    # the tracking figures are the runs' own: the report's numbers are in each session file
    runs = json.loads((tmp_path / "demo" / "report.json").read_text())["runs"]
    for name, figs in runs.items():
        with open(tmp_path / "demo" / "runs" / f"{name}.mcap", "rb") as f:
            meta = {m.name: m.metadata for m in make_reader(f).iter_metadata()}
        tracking = float(meta["summary"]["rmse_tracking_mocap_deg"])
        assert tracking == pytest.approx(figs["tracking_deg"])
        assert f"| {name} |" in text and f"{figs['tracking_deg']:.2f}°" in text

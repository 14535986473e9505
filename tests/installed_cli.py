"""The installed ``skinlearn`` command, run the way a user runs it: a subprocess."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

SKINLEARN = Path(sys.executable).parent / "skinlearn"


def skinlearn(*args: str | Path, cwd: str | Path | None = None) -> subprocess.CompletedProcess[str]:
    """Run ``skinlearn ARGS`` and capture its output (never raises on a non-zero exit). Tables
    are printed 300 columns wide, so that a test can find a long cell on one line."""
    return subprocess.run(
        [str(SKINLEARN), *map(str, args)],
        capture_output=True,
        text=True,
        cwd=cwd,
        timeout=600,
        env={**os.environ, "COLUMNS": "300"},
    )


def error_line(proc: subprocess.CompletedProcess[str]) -> str:
    """The one line a failed command printed on stderr (asserts it exited 1 with one line and
    no traceback)."""
    assert proc.returncode == 1, (proc.returncode, proc.stdout, proc.stderr)
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in proc.stderr, proc.stderr
    return lines[0]

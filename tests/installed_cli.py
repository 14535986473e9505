"""The installed ``skinlearn`` command, run the way a user runs it: a subprocess."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from contextlib import contextmanager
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


@contextmanager
def emulated_rig(folder: Path, *args: str | Path) -> Iterator[Path]:
    """``skinlearn rig emulate ARGS`` in the background, started in ``folder`` the way a lab
    starts it (NatNet unicast, an OS-chosen command port); yields the rig TOML it writes once
    it is up. On the way out it gets Ctrl-C and must exit 0 (its log, ``emulator.log``, is the
    assertion's message)."""
    rig, log = folder / "rig.toml", folder / "emulator.log"
    em = subprocess.Popen(
        [str(SKINLEARN), "rig", "emulate", *map(str, args), "--command-port", "0",
         "--unicast", "--write-rig", str(rig)],
        stdout=log.open("wb"), stderr=subprocess.STDOUT, cwd=folder,
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),  # xdist ignores it
    )  # fmt: skip
    try:
        deadline = time.monotonic() + 120
        while not rig.exists():
            assert em.poll() is None, log.read_text()
            assert time.monotonic() < deadline, "the emulator did not start"
            time.sleep(0.1)
        yield rig
    finally:
        em.send_signal(signal.SIGINT)
        try:
            em.wait(timeout=30)
        except subprocess.TimeoutExpired:
            em.kill()
            em.wait()
    assert em.returncode == 0, log.read_text()

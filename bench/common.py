"""Pieces the real-time benchmarks share: the emulator in its own process, and the baselines.

Two baselines tell the machine's share of a late tick from the code's: a loop that only sleeps
to the same deadlines (:func:`sleep_baseline`), and an idle process that runs beside the
benchmark and notes when it wakes late (:class:`StallWatch`), with the hypervisor's steal time
from ``/proc/stat`` over the same interval (:func:`steal_ms`). ``CLOCK_MONOTONIC`` is one clock
for every process, so a late tick can be matched with a stall the idle process saw.

    python bench/common.py watch SECONDS OUT.npy   # the idle process on its own
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

WATCH_SLEEP_NS = 1_000_000  # the idle process sleeps 1 ms at a time
WATCH_LATE_NS = 1_000_000  # and notes a wake-up more than 1 ms after it was due


def start_emulator(folder: Path) -> tuple[subprocess.Popen[bytes], Path]:
    """`skinlearn rig emulate` in its own process; returns it and the rig TOML it wrote."""
    toml = folder / "emulated-rig.toml"
    proc = subprocess.Popen(
        [sys.executable, "-m", "skinlearn", "rig", "emulate", "--command-port", "0",
         "--unicast", "--write-rig", str(toml)],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )  # fmt: skip
    deadline = time.monotonic() + 30
    while not toml.exists() and time.monotonic() < deadline:
        time.sleep(0.05)
    if not toml.exists():
        proc.kill()
        raise SystemExit("the emulator did not start")
    return proc, toml


def sleep_baseline(seconds: float, rate_hz: float) -> np.ndarray:
    """Lateness (ms) of a drift-free tick loop that does nothing but sleep: the OS's share."""
    period = 1e9 / rate_hz
    t0 = time.monotonic_ns()
    late = []
    for k in range(1, round(seconds * rate_hz)):
        target = t0 + round(k * period)
        delay = (target - time.monotonic_ns()) * 1e-9
        if delay > 0:
            time.sleep(delay)
        late.append(time.monotonic_ns() - target)
    return np.asarray(late) * 1e-6


def steal_ms() -> float | None:
    """CPU time the hypervisor has taken from this virtual machine since boot, summed over its
    CPUs, ms (``/proc/stat``, the ``steal`` column); None where there is no such counter."""
    try:
        fields = Path("/proc/stat").read_text().splitlines()[0].split()
    except OSError:
        return None
    if fields[0] != "cpu" or len(fields) < 9:
        return None
    return int(fields[8]) * 1000.0 / os.sysconf("SC_CLK_TCK")


def watch(seconds: float, out: Path) -> None:
    """Sleep 1 ms at a time for ``seconds``; save each late wake-up as (due, woke) ns."""
    clock = time.monotonic_ns
    stalls: list[tuple[int, int]] = []
    end = clock() + round(seconds * 1e9)
    stop = [False]
    signal.signal(signal.SIGTERM, lambda *_: stop.__setitem__(0, True))  # the run ended early
    while (t := clock()) < end and not stop[0]:
        time.sleep(WATCH_SLEEP_NS * 1e-9)
        woke = clock()
        if woke - (t + WATCH_SLEEP_NS) > WATCH_LATE_NS:
            stalls.append((t + WATCH_SLEEP_NS, woke))
    np.save(out, np.asarray(stalls, dtype=np.int64).reshape(-1, 2))


class StallWatch:
    """:func:`watch` in its own process beside a benchmark, and the steal time over it."""

    def __init__(self, seconds: float, folder: Path) -> None:
        self.seconds = seconds
        self.out = folder / "stalls.npy"
        self.steal0 = steal_ms()
        self.proc = subprocess.Popen(
            [sys.executable, __file__, "watch", str(seconds), str(self.out)]
        )

    def result(self) -> tuple[np.ndarray, float | None]:
        """Stop the watcher; its stalls (due, woke) ns, and the steal time over it, ms."""
        self.proc.terminate()  # it saves what it saw and exits
        self.proc.wait(timeout=60)
        steal = steal_ms()
        stolen = None if steal is None or self.steal0 is None else steal - self.steal0
        return np.load(self.out), stolen


def coinciding(late_ticks: np.ndarray, stalls: np.ndarray, margin_ns: int = 1_000_000) -> int:
    """How many late ticks, each (due, started) ns, overlap a stall (due, woke) ns of the idle
    process, within ``margin_ns`` (the idle process's own resolution)."""
    if len(late_ticks) == 0 or len(stalls) == 0:
        return 0
    hit = (late_ticks[:, None, 0] <= stalls[None, :, 1] + margin_ns) & (
        late_ticks[:, None, 1] >= stalls[None, :, 0] - margin_ns
    )
    return int(hit.any(axis=1).sum())


if __name__ == "__main__":
    if len(sys.argv) != 4 or sys.argv[1] != "watch":
        raise SystemExit("usage: python bench/common.py watch SECONDS OUT.npy")
    watch(float(sys.argv[2]), Path(sys.argv[3]))

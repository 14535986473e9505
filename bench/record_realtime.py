"""Recording in real time against the emulated rig: tick jitter, lost ticks, and kill -9.

Starts `skinlearn rig emulate` in its own process (pseudo-terminal boards + NatNet on
127.0.0.1), then in one run:

1. baseline: the same 85 Hz drift-free tick loop with no I/O at all (just the clock), whose
   lateness is what the OS scheduler alone costs;
2. `record` through the hardware rig for --seconds, reporting tick lateness p50/p99/max, late
   ticks (> 2 ms), ticks against planned, skin frames lost;
3. a recorder process killed with SIGKILL after --kill-after seconds, and how many seconds
   `inspect` recovers from what it left.

Goals (issue 4): p99 ≤ 2 ms, no tick lost; ≥ 19 s recovered after a kill at 20 s.
"""

from __future__ import annotations

import argparse
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from common import sleep_baseline, start_emulator

from skinlearn.record.inspect import read_session
from skinlearn.record.patterns import PatternConfig, generate
from skinlearn.record.session import SessionConfig, record
from skinlearn.rig.hardware import HardwareRig
from skinlearn.rig.open import load_rig_config


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=30.0)
    parser.add_argument("--rate", type=float, default=85.0)
    parser.add_argument("--kill-after", type=float, default=20.0)
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        emu, toml = start_emulator(folder)
        try:
            base = sleep_baseline(min(args.seconds, 10.0), args.rate)
            rig = HardwareRig(load_rig_config(toml))
            stats = record(
                rig,
                generate(PatternConfig(duration_s=args.seconds, warmup=False)),
                folder / "rt.mcap",
                SessionConfig(rate_hz=args.rate),
            )
            late = (
                np.asarray(
                    [t["late_ns"] for _, _, t in read_session(folder / "rt.mcap").decoded("/tick")]
                )
                * 1e-6
            )
            out = folder / "killed.mcap"
            rec = subprocess.Popen(
                [
                    sys.executable,
                    "-m",
                    "skinlearn",
                    "record",
                    "--rig",
                    str(toml),
                    "--out",
                    str(out),
                    "--no-warmup",
                    "--duration",
                    str(args.kill_after * 3),
                ],
                stdout=subprocess.DEVNULL,
                stderr=subprocess.DEVNULL,
            )
            while not out.exists():
                time.sleep(0.01)
            t_start = time.monotonic()
            time.sleep(args.kill_after)
            os.kill(rec.pid, signal.SIGKILL)
            killed_after = time.monotonic() - t_start
            rec.wait()
            src = read_session(out)
            ticks = src.decoded("/tick")
            recovered = (ticks[-1][1] - ticks[0][1]) * 1e-9 if ticks else 0.0
        finally:
            emu.send_signal(signal.SIGINT)
            emu.wait(timeout=10)

    print(f"recording against the emulated rig, {args.rate:g} Hz")
    print(f"{'loop':<28}{'p50 [ms]':>10}{'p99 [ms]':>10}{'max [ms]':>10}{'late>2ms':>10}")
    for name, arr in (("baseline (clock only)", base), ("record (hardware rig)", late)):
        print(
            f"{name:<28}{np.percentile(arr, 50):>10.3f}{np.percentile(arr, 99):>10.3f}"
            f"{arr.max():>10.3f}{int((arr > 2).sum()):>10d}"
        )
    print(f"p99 ratio record/baseline: {np.percentile(late, 99) / np.percentile(base, 99):.2f}")
    print(
        f"ticks {stats.ticks} of {stats.planned_ticks} planned; skin frames lost "
        f"{stats.skin_lost}; mocap gaps {stats.mocap_gaps}"
    )
    print(
        f"kill -9 after {killed_after:.1f} s: file {'complete' if src.complete else 'truncated'},"
        f" {recovered:.2f} s of ticks recovered"
    )


if __name__ == "__main__":
    main()

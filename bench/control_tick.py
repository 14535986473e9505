"""Controller timing: ONNX step vs torch eager, control-tick compute, and 85 Hz in real time.

In one run:

1. **estimator step** — the same LSTM (H = 30, the paper's size; F = 2 and 4 inputs) stepped
   one sample at a time by onnxruntime (through ``skinlearn.control.estimator.OnnxEstimator``,
   sources §10 session settings) and by torch eager (``torch.no_grad``, one thread), interleaved
   in blocks; p50/p99 back to back, and — what a control loop sees — each call after an
   11.8 ms sleep;

   and a **seed ensemble** (``--members`` K, H = 30 each) exported by ``skinlearn deploy``'s
   own exporter (one ONNX LSTM step of K·H units with the ``sigma`` output) beside the single
   model exported the same way, interleaved in blocks in the same run: p50/p99 and their
   ratio (issue 14's goal: the ensemble's p50 ≤ 50 µs back to back);
2. **tick compute** — a control tick (``Session.tick`` with ``ControlPolicy``) on the twin,
   everything in the tick except the wait: estimator, filter, law, safety, torque map,
   command, bookkeeping and queuing the log (MCAP written by the log's thread): back to back,
   and paced in real time at 85 Hz
   (with the pre-warm; thread CPU time beside the wall time shows what preemption adds), and
   the same with the live view on and off in ``--live-rounds`` interleaved pairs (``--live``: a
   ``LiveServer`` on 127.0.0.1 with one client, npm ``@foxglove/ws-protocol`` from
   ``tests/js``, subscribed to every channel), with the ratio of the p99s over all their ticks
   (issue 17's goal: within 10 %); and on a 3-segment twin with the
   3-segment law (issue 16's goal: p99 ≤ 0.5 ms at n = 3): one LSTM with three outputs (one
   ONNX call a tick, what ``skinlearn deploy`` writes for a 3-segment dataset), then three
   single-output LSTMs side by side (``PerSegment``, three calls) as a second row;
3. **85 Hz against ``skinlearn rig emulate``** — the hardware rig (serial boards on ptys,
   NatNet on 127.0.0.1) for ``--seconds``: ticks against planned, late ticks (> 2 ms after
   their deadline: missed deadlines), lateness p99, tick compute p99; plus two baselines of
   the machine's own: a sleep-only loop at the same rate just before, and an idle process
   beside the run that notes when it wakes late (``common.StallWatch``), with the late ticks
   that fall in one of its stalls, and the hypervisor's steal time over the run.

Goals (issue 8): tick compute p99 ≤ 0.5 ms; at 85 Hz against the emulator no missed deadline
in 60 s. ``--rt-priority N`` runs the ticks under SCHED_FIFO (Linux, if permitted);
``--spin S`` busy-waits the last S seconds before each tick (``ControllerConfig.spin_s``).
``--watchdog-ticks N`` relaxes the skin watchdog for the emulator run only: on a loaded 2-CPU
machine the emulated skin stream itself (measured with a bare read loop, no controller) goes
silent for 20–30 ms about once a minute, which the default 2-tick watchdog treats as a stop.

    python bench/control_tick.py [--bundle BUNDLE] [--seconds 60] [--rt-priority 0]
                                 [--members 5] [--only-step]
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
import warnings
from pathlib import Path
from typing import Any

import numpy as np
import torch
from common import StallWatch, coinciding, sleep_baseline, start_emulator
from torch import nn

from skinlearn.control.bundle import load_bundle
from skinlearn.control.config import ControllerConfig
from skinlearn.control.estimator import OnnxEstimator, PerSegment
from skinlearn.control.runner import ControlPolicy, run_trajectory, session_config
from skinlearn.control.schema import CONTROL
from skinlearn.control.trajectory import PRESETS, parse_trajectory, tabulate
from skinlearn.record.live import LiveServer
from skinlearn.record.session import Session, SessionConfig, SessionFault, run_session
from skinlearn.rig.hardware import HardwareRig
from skinlearn.rig.open import load_rig_config
from skinlearn.rig.sim import SimRig
from skinlearn.sim.config import TwinConfig

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
from stand_ins import twin_calibration

JS = Path(__file__).resolve().parents[1] / "tests" / "js"
GAP_S = 1 / 85.0
LATE_THRESHOLD_NS = round(SessionConfig.late_threshold_s * 1e9)


class Step(nn.Module):
    def __init__(self, f: int, h: int) -> None:
        super().__init__()
        self.lstm = nn.LSTM(f, h, batch_first=True)
        self.fc = nn.Linear(h, 1)

    def forward(
        self, x: torch.Tensor, h: torch.Tensor, c: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        z, (h2, c2) = self.lstm((x / 1000.0).unsqueeze(1), (h, c))
        return self.fc(z[:, 0, :]), h2, c2


def export(model: Step, f: int, h: int, path: Path, rate_hz: float = 85.0) -> Path:
    import onnx

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        torch.onnx.export(
            model,
            (torch.zeros(1, f), torch.zeros(1, 1, h), torch.zeros(1, 1, h)),
            str(path),
            input_names=["x", "h", "c"],
            output_names=["y", "h_out", "c_out"],
            dynamo=False,
        )
    m = onnx.load(str(path))
    names = ["pwm_a", "skin_a"] if f == 2 else ["pwm_a", "pwm_b", "skin_a", "skin_b"]
    for k, v in {
        "features": ",".join(names),
        "rate_hz": str(rate_hz),
        "hidden_size": str(h),
    }.items():
        p = m.metadata_props.add()
        p.key, p.value = k, v
    onnx.save(m, str(path))
    return path


def export_n_outputs(path: Path, n: int, h: int) -> Path:
    """A deployed-format LSTM of ``n`` segments' duties A and skins A (``pwm_a1, skin_a1,
    pwm_a2, …``) with ``n`` outputs, through skinlearn's own export (untrained weights: the
    cost of a step does not depend on them)."""
    from skinlearn.deploy.export import export_onnx
    from skinlearn.train.model import CurvatureLSTM

    names = [f"{k}_a{i + 1}" for i in range(n) for k in ("pwm", "skin")]
    torch.manual_seed(0)
    model = CurvatureLSTM(len(names), h, 0.0, False, n).eval()
    meta = {"features": ",".join(names), "rate_hz": "85.0", "hidden_size": str(h)}
    export_onnx(model, path, {**meta, "outputs": str(n)})
    return path


def pct(a: list[float] | np.ndarray, q: float) -> float:
    return float(np.percentile(np.asarray(a), q))


def estimator_latency(folder: Path, n: int, n_gap: int) -> list[tuple[str, str, float, float]]:
    torch.set_num_threads(1)
    rows = []
    for f in (2, 4):
        torch.manual_seed(0)
        model = Step(f, 30).eval()
        est = OnnxEstimator(export(model, f, 30, folder / f"lstm{f}.onnx"))
        x = [0.4] * (f // 2) + [500.0] * (f // 2)
        xt = torch.tensor([x], dtype=torch.float32)
        h = torch.zeros(1, 1, 30)
        c = torch.zeros(1, 1, 30)

        def torch_step(model: Step = model, xt: torch.Tensor = xt) -> None:
            nonlocal h, c
            with torch.no_grad():
                _, h, c = model(xt, h, c)

        for _ in range(200):
            torch_step()
        ort_t: list[float] = []
        torch_t: list[float] = []
        pc = time.perf_counter_ns
        for _ in range(n // 500):  # interleaved blocks: both see the same machine load
            for _ in range(500):
                t0 = pc()
                est.step(x)
                ort_t.append((pc() - t0) * 1e-3)
            for _ in range(500):
                t0 = pc()
                torch_step()
                torch_t.append((pc() - t0) * 1e-3)
        ort_g: list[float] = []
        torch_g: list[float] = []
        for _ in range(n_gap):
            time.sleep(GAP_S)
            t0 = pc()
            est.step(x)
            ort_g.append((pc() - t0) * 1e-3)
            time.sleep(GAP_S)
            t0 = pc()
            torch_step()
            torch_g.append((pc() - t0) * 1e-3)
        rows += [
            (f"onnxruntime, F={f}", "back to back", pct(ort_t, 50), pct(ort_t, 99)),
            (f"torch eager, F={f}", "back to back", pct(torch_t, 50), pct(torch_t, 99)),
            (f"onnxruntime, F={f}", "after 11.8 ms sleep", pct(ort_g, 50), pct(ort_g, 99)),
            (f"torch eager, F={f}", "after 11.8 ms sleep", pct(torch_g, 50), pct(torch_g, 99)),
        ]
    return rows


def ensemble_latency(folder: Path, n: int, members: int) -> list[tuple[str, float, float]]:
    """p50/p99 (µs) of one onnxruntime step of a single model and of a ``members`` ensemble
    (H = 30 each), both exported by ``skinlearn.deploy.export.export_onnx``, interleaved in
    blocks of 500 calls so that both see the same machine load."""
    from skinlearn.deploy.export import export_onnx
    from skinlearn.train.model import CurvatureEnsemble, CurvatureLSTM

    rows = []
    for f in (2, 4):
        torch.manual_seed(0)
        parts = [CurvatureLSTM(f, 30, dropout=0.0) for _ in range(members)]
        names = ["pwm_a", "skin_a"] if f == 2 else ["pwm_a", "pwm_b", "skin_a", "skin_b"]
        meta = {"features": ",".join(names), "rate_hz": "85.0"}
        models = {"single": parts[0], f"ensemble of {members}": CurvatureEnsemble(parts)}
        ests = {}
        for name, m in models.items():
            path = folder / f"{name.replace(' ', '_')}{f}.onnx"
            export_onnx(m.eval(), path, {**meta, "hidden_size": str(m.hidden)})
            ests[name] = OnnxEstimator(path)
        x = [0.4] * (f // 2) + [500.0] * (f // 2)
        times: dict[str, list[float]] = {name: [] for name in ests}
        pc = time.perf_counter_ns
        for _ in range(n // 500):
            for name, est in ests.items():
                for _ in range(500):
                    t0 = pc()
                    est.step(x)
                    times[name].append((pc() - t0) * 1e-3)
        rows += [(f"{name}, F={f}", pct(t, 50), pct(t, 99)) for name, t in times.items()]
    return rows


def tick_compute(
    estimator: OnnxEstimator | PerSegment,  # one n-output model, or n single ones
    folder: Path,
    seconds: float,
    realtime: bool,
    rt_priority: int,
    spin_s: float,
    segments: int = 1,
    live: bool = False,
) -> dict[str, Any]:
    cfg = ControllerConfig(warmup=False, spin_s=spin_s).with_geometry((0.124,) * segments, "table")
    rig = SimRig(TwinConfig(segments=segments), realtime=realtime)
    ref = tabulate(parse_trajectory("uni-high", segments), 85.0, seconds, cfg.curvature_limit_rad)
    estimator.reset()
    policy = ControlPolicy(estimator, twin_calibration(), cfg, ref, 85.0)
    timing: dict[str, np.ndarray] = {}

    def keep(session: Session) -> dict[str, float]:
        timing["compute"] = np.frombuffer(session.compute, dtype=np.int64) * 1e-3
        timing["cpu"] = np.frombuffer(session.cpu, dtype=np.int64) * 1e-3
        return {}

    server = LiveServer(port=0) if live else None
    client = None
    if server is not None:  # one viewer, subscribed to everything, reading all the while
        client = subprocess.Popen(
            ["node", str(JS / "live_client.mjs"), server.url, str(seconds + 30), "read"],
            stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True,
        )  # fmt: skip
        time.sleep(1.0)  # connected before tick 0
    if rt_priority > 0:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(rt_priority))
    try:
        st = run_session(rig, policy, folder / f"tick-{realtime}-{segments}-{live}.mcap",
                         session_config(cfg, 85.0, rig.info.skin_rate_hz), on_end=keep,
                         live=server)  # fmt: skip
    finally:
        if rt_priority > 0:
            os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
        received = 0
        if server is not None and client is not None:
            out, _ = client.communicate(timeout=seconds + 60)  # it ends at the stop event
            server.close()
            received = sum(s["count"] for s in json.loads(out)["seen"].values())
    comp, cpu = timing["compute"], timing["cpu"]
    return {
        "ticks": float(st.ticks),
        "p50": pct(comp, 50),
        "p99": pct(comp, 99),
        "max": float(comp.max()),
        "cpu_p50": pct(cpu, 50),
        "cpu_p99": pct(cpu, 99),
        "late": float(st.late_ticks),
        "received": float(received),
        "samples": comp,
    }


def live_ratio(est: OnnxEstimator, folder: Path, args: argparse.Namespace) -> None:
    """Tick compute in real time at 85 Hz with and without the live view (one client
    subscribed to everything), ``--live-rounds`` pairs of 20 s runs in the order off, on,
    on, off, …, so a drift of the machine's speed weighs on both alike; the p99 of all ticks
    of each side, their ratio (issue 17's goal: ≤ 1.10) and each pair's ratio."""
    print(f"\n2b. tick compute with and without --live, {args.live_rounds} pairs of 20 s, µs")
    print(f"{'run':18s} {'ticks':>6s} {'p50':>7s} {'p99':>7s}  messages")
    kept: dict[bool, list[np.ndarray]] = {False: [], True: []}
    pairs = []
    for r in range(args.live_rounds):
        this: dict[bool, float] = {}
        for live in (False, True) if r % 2 == 0 else (True, False):
            res = tick_compute(est, folder, 20.0, True, args.rt_priority, args.spin, 1, live)
            kept[live].append(res["samples"])
            this[live] = res["p99"]
            got = f"{res['received']:.0f}" if live else ""
            print(f"{'live' if live else 'off':4s} (pair {r + 1}){'':5s} {res['ticks']:6.0f} "
                  f"{res['p50']:7.1f} {res['p99']:7.1f}  {got}")  # fmt: skip
        pairs.append(this[True] / this[False])
    on, off = (pct(np.concatenate(kept[v]), 99) for v in (True, False))
    print(f"tick p99 over every tick, --live {on:.1f} µs, without {off:.1f} µs: ratio "
          f"{on / off:.3f} (goal ≤ 1.10); each pair's ratio "
          f"{', '.join(f'{p:.3f}' for p in pairs)}")  # fmt: skip


def has_live_client() -> bool:
    import importlib.util

    return (
        importlib.util.find_spec("foxglove") is not None
        and shutil.which("node") is not None
        and (JS / "node_modules" / "@foxglove" / "ws-protocol").exists()
    )


def late_ticks(mcap: Path, period_ns: int) -> tuple[np.ndarray, int]:
    """From a session's control log: the late ticks as (due, started) ns, and how many ticks
    sent their command after the next tick was due (overran their period)."""
    from mcap.reader import make_reader

    late, overran = [], 0
    with mcap.open("rb") as f:
        for _, _, msg in make_reader(f).iter_messages(topics=[CONTROL.name]):
            rec = json.loads(msg.data)
            late_ns = round(rec["late_us"] * 1e3)
            if late_ns > LATE_THRESHOLD_NS:
                late.append((msg.log_time - late_ns, msg.log_time))
            if late_ns + rec["command_us"] * 1e3 > period_ns:
                overran += 1
    return np.asarray(late, dtype=np.int64).reshape(-1, 2), overran


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--bundle", type=Path, help="a bundle (default: an exported LSTM)")
    parser.add_argument("--seconds", type=float, default=60.0, help="the emulator run")
    parser.add_argument("--steps", type=int, default=10000, help="estimator steps per engine")
    parser.add_argument("--rt-priority", type=int, default=0)
    parser.add_argument(
        "--spin", type=float, default=0.0, help="ControllerConfig.spin_s for every run, s"
    )
    parser.add_argument("--members", type=int, default=5, help="the ensemble's size (1b)")
    parser.add_argument("--only-step", action="store_true", help="sections 1 and 1b only")
    parser.add_argument("--skip-emulator", action="store_true")
    parser.add_argument("--only-emulator", action="store_true")
    parser.add_argument(
        "--live-rounds", type=int, default=3, help="pairs of 20 s runs with and without --live"
    )
    parser.add_argument("--keep", type=Path, help="copy the emulator session's MCAP here")
    parser.add_argument(
        "--watchdog-ticks",
        type=int,
        help="override the skin watchdog for the emulator run (the emulated stream itself "
        "stalls for 20-30 ms about once a minute on a loaded 2-CPU machine)",
    )
    args = parser.parse_args()
    if not 0 <= args.live_rounds <= 20:
        raise SystemExit("--live-rounds: expected 0 … 20")
    print(
        f"load average before: {os.getloadavg()[0]:.2f} on {os.cpu_count()} CPUs; "
        f"spin {args.spin * 1e3:g} ms, rt priority {args.rt_priority}"
    )
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        if not args.only_emulator:
            print("\n1. estimator step, µs (H = 30)")
            print(f"{'engine':24s} {'timing':22s} {'p50':>8s} {'p99':>8s}")
            for name, how, p50, p99 in estimator_latency(folder, args.steps, 300):
                print(f"{name:24s} {how:22s} {p50:8.1f} {p99:8.1f}")
            print(f"\n1b. deployed step, single model vs ensemble of {args.members}, µs "
                  "(H = 30 each, back to back, interleaved)")  # fmt: skip
            print(f"{'model':24s} {'p50':>8s} {'p99':>8s} {'p50 / single':>13s}")
            rows = ensemble_latency(folder, args.steps, args.members)
            for i, (name, p50, p99) in enumerate(rows):
                single = rows[i - i % 2][1]
                print(f"{name:24s} {p50:8.1f} {p99:8.1f} {p50 / single:13.2f}")
            if args.only_step:
                return
        else:
            export(Step(2, 30).eval(), 2, 30, folder / "lstm2.onnx")

        if args.bundle is not None:
            b = load_bundle(args.bundle)
            est, cal, rate = b.estimator, b.calibration, b.rate_hz
            controller = b.controller
        else:
            est = OnnxEstimator(folder / "lstm2.onnx")
            cal, rate, controller = twin_calibration(), 85.0, ControllerConfig()

        print("\n2. control-tick compute (everything but the wait), µs")
        print(f"{'mode':30s} {'ticks':>6s} {'p50':>7s} {'p99':>7s} {'max':>8s} "
              f"{'cpu p50':>8s} {'cpu p99':>8s}")  # fmt: skip
        # n = 3: one LSTM with three outputs (one ONNX call a tick) and, as a second row,
        # three single-segment LSTMs side by side (PerSegment), each with the 3-segment law
        # and its 3 × 9 regressor, beside n = 1 in the same run (goal p99 ≤ 0.5 ms at n = 3).
        three = OnnxEstimator(export_n_outputs(folder / "lstm3out.onnx", 3, 30))
        per_segment = PerSegment([OnnxEstimator(folder / "lstm2.onnx") for _ in range(3)])
        modes = [("twin, back to back", False, 120.0, 1, est, False),
                 ("twin, real time 85 Hz", True, 20.0, 1, est, False)]  # fmt: skip
        modes += [("n=3, back to back", False, 60.0, 3, three, False),
                  ("n=3, real time 85 Hz", True, 20.0, 3, three, False),
                  ("n=3 PerSegment, back to back", False, 60.0, 3, per_segment, False),
                  ("n=3 PerSegment, real time", True, 20.0, 3, per_segment, False)]  # fmt: skip
        p99: dict[tuple[int, bool, bool], float] = {}  # (segments, real time, live) → p99
        for label, realtime, secs, n_seg, e, live in [] if args.only_emulator else modes:
            r = tick_compute(e, folder, secs, realtime, args.rt_priority, args.spin, n_seg, live)
            if e is not per_segment:
                p99[n_seg, realtime, live] = r["p99"]
            got = f"  (the client got {r['received']:.0f} messages)" if live else ""
            print(f"{label:30s} {r['ticks']:6.0f} {r['p50']:7.1f} {r['p99']:7.1f} "
                  f"{r['max']:8.1f} {r['cpu_p50']:8.1f} {r['cpu_p99']:8.1f}{got}")  # fmt: skip
        if args.only_emulator or args.live_rounds == 0:
            pass
        elif has_live_client():
            live_ratio(est, folder, args)
        else:
            print("(no live run: needs foxglove-sdk, node and tests/js/node_modules)")
        if (3, True, False) in p99:
            n3 = [p99[3, False, False], p99[3, True, False]]
            back, real = n3[0] / p99[1, False, False], n3[1] / p99[1, True, False]
            verdict = "met" if n3[1] <= 500 else "NOT met"
            print(
                f"n = 3 / n = 1 tick compute p99: back to back {back:.2f}×, real time {real:.2f}× "
                f"(goal at n = 3, in real time: p99 ≤ 500 µs; {verdict} here; back to back the "
                "twin runs on virtual time and the log compresses inline)"
            )

        if args.skip_emulator:
            return
        print(f"\n3. {rate:g} Hz against 'skinlearn rig emulate', {args.seconds:g} s")
        base = sleep_baseline(10.0, rate)
        print(
            f"sleep-only loop lateness: p50 {pct(base, 50):.3f} ms, p99 {pct(base, 99):.3f} "
            f"ms, max {base.max():.3f} ms, > 2 ms: {(base > 2).sum()}"
        )
        emu, toml = start_emulator(folder)
        try:
            rig = HardwareRig(load_rig_config(toml))
            cfg = dataclasses.replace(controller, warmup=False, spin_s=args.spin)
            if args.watchdog_ticks is not None:
                cfg = dataclasses.replace(cfg, watchdog_ticks=args.watchdog_ticks)
                print(f"(skin watchdog relaxed to {args.watchdog_ticks} ticks for this run)")
            est.reset()
            watcher = StallWatch(args.seconds + 3.0, folder)
            try:
                r = run_trajectory(
                    rig,
                    est,
                    cal,
                    PRESETS["uni-low"],
                    cfg,
                    duration_s=args.seconds,
                    rate_hz=rate,
                    out=folder / "emulated.mcap",
                    rt_priority=args.rt_priority,
                )
            except SessionFault as e:  # a finding, not a crash of the bench
                print(f"FAULT: {e}")
                r = e.result
            stalls, stolen = watcher.result()
        finally:
            emu.terminate()
            emu.wait(timeout=10)
            if args.keep is not None:
                args.keep.mkdir(parents=True, exist_ok=True)
                shutil.copy(folder / "emulated.mcap", args.keep / "emulated.mcap")
        st = r.session
        print(
            f"ended {st.ended}; ticks {st.ticks} of {st.planned_ticks}; missed deadlines "
            f"(late > 2 ms) {st.late_ticks}; lateness p99 {st.late_p99_ms:.3f} ms, max "
            f"{st.late_max_ms:.3f} ms"
        )
        print(
            f"tick compute p50 {st.compute_p50_ms * 1e3:.1f} µs, p99 "
            f"{st.compute_p99_ms * 1e3:.1f} µs, max {st.compute_max_ms * 1e3:.1f} µs; cpu "
            f"p99 {st.cpu_p99_ms * 1e3:.1f} µs; skin frames {st.skin_frames}, mocap frames "
            f"{st.mocap_frames}; longest skin silence "
            f"{st.max_skin_silence_ms:.1f} ms"
        )
        late, overran = late_ticks(folder / "emulated.mcap", round(1e9 / rate))
        long = (stalls[:, 1] - stalls[:, 0]) * 1e-6 if len(stalls) else np.zeros(0)
        print(
            f"an idle process beside it (1 ms sleeps) woke > 2 ms late {(long > 2).sum()} "
            f"times, longest {long.max() if len(long) else 0:.1f} ms; late ticks during one "
            f"of its stalls (> 1 ms): {coinciding(late, stalls)} of {len(late)}; ticks "
            f"whose command went out after the next tick was due: {overran}"
        )
        if stolen is not None:
            share = stolen / (1e3 * watcher.seconds * (os.cpu_count() or 1))
            print(
                f"hypervisor steal over the run: {stolen:.0f} ms of CPU time "
                f"({share:.2%} of the CPUs)"
            )
        untrained = "" if args.bundle else " (an untrained LSTM: pass --bundle for real figures)"
        print(
            f"tracking RMSE (mocap) {r.rmse_tracking_mocap_deg:.2f}°, estimation RMSE "
            f"{r.rmse_estimation_mocap_deg:.2f}°{untrained}"
        )
    print(f"\nload average after: {os.getloadavg()[0]:.2f}")


if __name__ == "__main__":
    main()

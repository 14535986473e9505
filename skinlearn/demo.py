"""The whole job on the twin, end to end, and a report that puts the paper's numbers beside ours.

record the uni set (8 × 150 s at 85 Hz) and the bi set (7 sessions, 30 min at 60 Hz) plus a
test session of each → build both datasets → train both in one grid, β selection over hidden
sizes 20 and 30 (the paper's 30 and the next smaller; the full sweep is ``skinlearn train
--hidden 10,20,30,40,50``) → calibrate-pwm → deploy → run the paper's four trajectories →
``report.md`` with the figures; every number in it is read from what this run produced.
``quick`` shrinks every step (fewer, shorter sessions; one hidden size; short runs) for a smoke
test of about a minute. :func:`run_demo`'s options add sections: two segments
(:func:`run_segments`, :func:`run_segments_estimated`), the MuJoCo rod plant (``make demo
PLANT=rod``: the rod's shape beside the PCC arc of the same tip angle; the rod under gravity,
:func:`run_gravity`), another run's figures beside this run's (``beside``), and models trained
on the real juneduke recordings (``realdata``; ``make demo REALDATA=1`` trains them first with
``make realdata``, about 20 min on 2 busy cores, so not in every demo).
"""

from __future__ import annotations

import dataclasses
import json
import math
import signal
import time
from collections.abc import Callable, Iterable, Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from skinlearn.calibrate.experiment import CalibrationConfig
from skinlearn.calibrate.report import plot as plot_calibration
from skinlearn.calibrate.run import calibrate
from skinlearn.config import ConfigError
from skinlearn.control.bundle import load_bundle
from skinlearn.control.config import ControllerConfig
from skinlearn.control.estimator import MocapFeedback
from skinlearn.control.runner import RunResult, run_trajectory
from skinlearn.control.trajectory import PAPER_RMSE_DEG, parse_trajectory
from skinlearn.data.build import BuildSettings, build_dataset
from skinlearn.data.info import plot_session
from skinlearn.deploy.export import deploy
from skinlearn.record.patterns import PAPER_RATE_HZ, PatternConfig, generate, generate_segments
from skinlearn.record.session import Interrupted, SessionConfig, SessionStats, record
from skinlearn.rig.sim import SimRig
from skinlearn.sim.config import PlantConfig, TwinConfig
from skinlearn.sim.plot import plot_rod_shapes
from skinlearn.train.config import TrainConfig
from skinlearn.train.loop import Status
from skinlearn.train.sweep import fit, sweep
from skinlearn.train.table import model_table

# The paper's datasets (points per split) and test RMSE (°); its runs: PAPER_RMSE_DEG.
PAPER: dict[str, Any] = {
    "uni": {"points": 115_410, "train": 80_786, "alpha": 17_312, "beta": 17_312, "test_rmse": 0.86},
    "bi": {"points": 107_090, "train": 74_962, "alpha": 16_064, "beta": 16_064, "test_rmse": 1.95},
}


@dataclass(frozen=True)
class DemoPlan:
    sessions: dict[str, int]
    duration_s: dict[str, float]
    rate_hz: dict[str, float]
    hidden: tuple[int, ...]
    max_epochs: int
    run_s: float
    #: the 2-segment estimator's set: bi sessions per mounting and their length (s)
    seg_sessions: int = 2
    seg_duration_s: float = 150.0

    @classmethod
    def full(cls) -> DemoPlan:
        return cls(
            {"uni": 8, "bi": 7},
            {"uni": 150.0, "bi": 1800.0 / 7},
            {k: PAPER_RATE_HZ[k] for k in ("uni", "bi")},
            (20, 30),
            3000,
            120.0,
        )

    @classmethod
    def quick(cls) -> DemoPlan:
        return cls(
            {"uni": 3, "bi": 3},
            {"uni": 60.0, "bi": 60.0},
            {k: PAPER_RATE_HZ[k] for k in ("uni", "bi")},
            (30,),
            60,
            40.0,
            1,
            40.0,
        )


def stopped_by_signal(stats: SessionStats) -> None:
    """A signal that ended one of the demo's sessions ends the demo: the session vented and
    finished its file; the demo raises :class:`Interrupted` (exit 128 + the signal)."""
    if stats.ended == "interrupted" and stats.signal:
        raise Interrupted(signal.Signals[stats.signal])


def _record(out: Path, name: str, rig: SimRig, actuation: Any, rate_hz: float) -> Path:
    """One of the demo's sessions, into ``out/raw/NAME.mcap``."""
    path = out / "raw" / f"{name}.mcap"
    stopped_by_signal(record(rig, actuation, path, SessionConfig(rate_hz=rate_hz)))
    return path


def _run(out: Path, stem: str, rig: SimRig, *loop: Any, run_s: float, **kw: Any) -> RunResult:
    """One closed-loop run (``loop``: ``run_trajectory``'s estimator, calibration, trajectory
    and controller) into ``out/runs/STEM.mcap`` and its figures ``out/runs/STEM-*.png``."""
    runs = out / "runs"
    res = run_trajectory(  # type: ignore[misc]  # mypy cannot count loop's four arguments
        rig, *loop, duration_s=run_s, out=runs / f"{stem}.mcap", figures=runs / stem, **kw
    )
    stopped_by_signal(res.session)
    return res


@contextmanager
def _timed(walls: dict[str, float], step: str) -> Iterator[None]:
    """``walls[step]``: the wall time of the ``with`` block, s."""
    t = time.monotonic()
    yield
    walls[step] = time.monotonic() - t


SEGMENT_RUNS = ("uni-low", "uni-high", "bi-low", "bi-high", "s-bend")
MOUNTINGS = ("table", "hanging")
# The rod with gravity in its bending plane: hanging (base tangent down) and the horizontal
# cantilever (plane vertical, base tangent level: tilt π/2 from hanging, sagging toward B).
GRAVITY_MOUNTS: tuple[tuple[str, float], ...] = (("hanging", 0.0), ("tilt", math.pi / 2))
GRAVITY_LAWS = ("PCC", "PCC + gravity")


def run_segments(
    out: Path,
    calibration: Any,
    run_s: float,
    say: Callable[[str], None] = print,
    plant: PlantConfig | None = None,
) -> dict[tuple[str, str], RunResult]:
    """The two-segment section: every trajectory of ``SEGMENT_RUNS`` on a 2-segment twin (of
    ``plant``: the PCC chain by default, or a 2-segment rod) at every mounting of
    ``MOUNTINGS``, motion capture as the estimate, ``run_s`` of tracking (no warm-up: the skins
    play no part), the single-segment calibration on each segment."""
    loop = (MocapFeedback(2), calibration, ControllerConfig(warmup=False), run_s)
    return _segment_runs(out, "n2", "", *loop, say, plant or PlantConfig(), rate_hz=85.0)


def _segment_runs(
    out: Path,
    prefix: str,
    what: str,
    estimator: Any,
    calibration: Any,
    controller: ControllerConfig,
    run_s: float,
    say: Callable[[str], None],
    plant: PlantConfig,
    **kw: Any,
) -> dict[tuple[str, str], RunResult]:
    """Every run of ``SEGMENT_RUNS`` × ``MOUNTINGS`` on a 2-segment twin of ``plant`` closed on
    ``estimator`` (reset before each), into ``out/runs/PREFIX-<mounting>-<trajectory>``."""
    runs = {}
    for mounting in MOUNTINGS:
        twin_cfg = TwinConfig(seed=700, segments=2, mounting=mounting, plant=plant)  # type: ignore[arg-type]
        cfg = controller.with_geometry((twin_cfg.segment.length_m,) * 2, mounting)
        for name in SEGMENT_RUNS:
            say(f"run 2 segments{what}, {mounting}, {name}")
            estimator.reset()
            loop = (estimator, calibration, parse_trajectory(name, 2), cfg)
            stem = f"{prefix}-{mounting}-{name}"
            runs[mounting, name] = _run(out, stem, SimRig(twin_cfg), *loop, run_s=run_s, **kw)
    return runs


def rod_sag_deg(mounting: str, tilt_rad: float) -> float:
    """The rod's tip angle at rest with both compartments vented (°): what gravity alone
    bends it to at this mounting (0 on the table)."""
    from skinlearn.sim.rod import RodTwin

    rod = RodTwin(
        TwinConfig(plant=PlantConfig(kind="rod"), mounting=mounting, tilt_rad=tilt_rad)  # type: ignore[arg-type]
    )
    rod.advance(3_000_000_000)  # 15 slow time constants
    return math.degrees(rod.q)


def run_gravity(
    out: Path, bundles: dict[str, Any], run_s: float, say: Callable[[str], None] = print
) -> dict[tuple[str, str, str], RunResult]:
    """The gravity section on the rod plant: at each mounting of ``GRAVITY_MOUNTS`` the
    paper's four trajectories with the skins' estimator of ``bundles`` (trained on the table),
    once with the single-segment PCC law as deployed (no gravity in its model) and once with
    the same law given the mounting (``ControllerConfig.with_geometry``: the gravity column
    :math:`\\partial G/\\partial(mL^2)` in the regressor, Θ̂'s mass from the nominal)."""
    runs = {}
    for mounting, tilt in GRAVITY_MOUNTS:
        twin_cfg = TwinConfig(
            seed=500,
            plant=PlantConfig(kind="rod"),
            mounting=mounting,  # type: ignore[arg-type]
            tilt_rad=tilt,
        )
        where = _mount_label(mounting, tilt)
        for kind, bundle in bundles.items():
            table_law = bundle.controller
            laws = {
                "PCC": table_law,
                "PCC + gravity": table_law.with_geometry(
                    (twin_cfg.segment.length_m,), mounting, tilt
                ),
            }
            for level in ("low", "high"):
                name = f"{kind}-{level}"
                for law, cfg in laws.items():
                    say(f"run {name} on the rod, {where}, law {law}")
                    stem = f"rod-{mounting}-{name}-{'g' if law != 'PCC' else 'pcc'}"
                    loop = (bundle.estimator, bundle.calibration, parse_trajectory(name), cfg)
                    runs[where, name, law] = _run(out, stem, SimRig(twin_cfg), *loop, run_s=run_s)
    return runs


def _mount_label(mounting: str, tilt_rad: float) -> str:
    return mounting if mounting != "tilt" else f"tilt {math.degrees(tilt_rad):g}°"


@dataclass
class SegmentEstimate:
    """The two-segment estimator's chain: the dataset's counts, the training report (the
    n-output model and the per-segment baseline), the ONNX parity and the closed-loop runs."""

    counts: dict[str, int]
    report: Any
    parity_rad: float
    runs: dict[tuple[str, str], RunResult]
    #: the plant they ran on: "pcc" or "rod"
    plant: str = "pcc"


def run_segments_estimated(
    out: Path,
    calibration_path: Path,
    plan: DemoPlan,
    say: Callable[[str], None] = print,
    progress: Callable[[str, Status], None] | None = None,
    plant: PlantConfig | None = None,
) -> SegmentEstimate:
    """The two-segment section closed on a skin estimator, on a 2-segment twin of ``plant``
    (the PCC chain by default, or a 2-segment rod): ``plan.seg_sessions`` bi
    sessions of ``plan.seg_duration_s`` per mounting (one pattern per segment,
    :func:`generate_segments`) plus a test session on the table, one dataset (both
    segments' curvatures as targets), one model with two outputs (H = 30; the per-segment
    models beside it), one ONNX step, and every run of ``SEGMENT_RUNS`` × ``MOUNTINGS``
    closed on it with the bundle's warm-up."""
    plant = plant or PlantConfig()

    def twin(seed: int, mounting: str) -> SimRig:
        return SimRig(TwinConfig(seed=seed, segments=2, mounting=mounting, plant=plant))  # type: ignore[arg-type]

    paths = []
    count = plan.seg_sessions
    for m, mounting in enumerate(MOUNTINGS):
        for i in range(count + (1 if m == 0 else 0)):  # and a test session on the table
            seed = 801 + 10 * m + i
            name = f"n2-{mounting}-{'test-' if i == count else ''}s{seed}"
            say(f"record {name}")
            pattern = PatternConfig(kind="bi", duration_s=plan.seg_duration_s, seed=seed)
            actuation = generate_segments(pattern, 2)
            paths.append(_record(out, name, twin(seed, mounting), actuation, 85.0))
    say("dataset build n2")
    built = build_dataset(
        paths,
        out / "data" / "n2",
        BuildSettings(test=tuple(p.stem for p in paths if "-test-" in p.stem), overwrite=True),
        on_warning=lambda w: None,
    )
    say("train n2 (one model, 2 outputs; per-segment models beside it)")
    report = fit(
        out / "data" / "n2",
        out / "models" / "n2",
        TrainConfig(max_epochs=plan.max_epochs),
        hidden=(30,),
        progress=None if progress is None else lambda run, s: progress(f"n2 {run}", s),
        jobs=0,
    )
    say("deploy n2")
    dep = deploy(out / "models" / "n2", calibration_path, out / "bundles" / "n2")
    b = load_bundle(out / "bundles" / "n2")
    loop = (b.estimator, b.calibration, b.controller, plan.run_s)
    runs = _segment_runs(out, "n2est", " on the estimator", *loop, say, plant)
    return SegmentEstimate(built.manifest.counts, report, dep.parity_max_rad, runs, plant.kind)


def run_demo(
    out: str | Path,
    quick: bool = False,
    say: Callable[[str], None] = print,
    progress: Callable[[str, Status], None] | None = None,
    segments: int = 1,
    plant: str = "pcc",
    beside: Path | None = None,
    gravity: bool = True,
    run_s: float | None = None,
    realdata: Sequence[Path] = (),
) -> Path:
    """Run the pipeline into ``out`` and return the report's path. ``say`` hears each step;
    ``progress(label, status)`` follows the training of each model ("uni H=30", …);
    ``segments = 2`` adds the two-segment section; ``plant``: "pcc" or "rod"; ``gravity`` (on
    the rod) the rod under gravity; ``beside``: another run's ``report.json`` (the PCC twin's),
    read when the report is written, so both runs can go side by side; ``run_s`` overrides
    the plan's seconds per closed-loop run; ``realdata``: model folders trained on real
    recordings (``make realdata``) whose figures the report's real-data section puts beside
    the twin's (read from their metrics, :func:`skinlearn.train.table.model_table`)."""
    real = model_table(list(realdata)) if realdata else []  # refuse a bad folder before the run
    if segments not in (1, 2):
        raise ValueError(f"segments must be 1 or 2, got {segments}")
    out = Path(out)
    plan = DemoPlan.quick() if quick else DemoPlan.full()
    if run_s is not None:
        if not (math.isfinite(run_s) and 0 < run_s <= 3600):
            raise ConfigError(f"--run-seconds: expected a number in (0, 3600] s, got {run_s!r}")
        plan = dataclasses.replace(plan, run_s=run_s)
    plant_cfg = PlantConfig(kind=plant)  # type: ignore[arg-type]
    if beside is not None and Path(beside).exists():
        _read_beside(beside)  # a bad file fails now, not after the run

    def twin(seed: int) -> SimRig:
        return SimRig(TwinConfig(seed=seed, plant=plant_cfg))

    t0 = time.monotonic()
    walls: dict[str, float] = {}
    data: dict[str, dict[str, Any]] = {}
    for kind, seed0 in (("uni", 1), ("bi", 101)):
        paths = []
        with _timed(walls, f"record {kind}"):
            for i in range(plan.sessions[kind] + 1):  # the last: the test session
                seed = seed0 + i
                name = f"{kind}-s{seed}" if i < plan.sessions[kind] else f"{kind}-test-s{seed}"
                say(f"record {name}")
                pattern = PatternConfig(kind=kind, duration_s=plan.duration_s[kind], seed=seed)  # type: ignore[arg-type]
                paths.append(_record(out, name, twin(seed), generate(pattern), plan.rate_hz[kind]))
        with _timed(walls, f"dataset {kind}"):
            say(f"dataset build {kind}")
            built = build_dataset(
                paths,
                out / "data" / kind,
                BuildSettings(test=(paths[-1].stem,), features=kind, overwrite=True),
                on_warning=lambda w: None,
            )
            plot_session(out / "data" / kind, out / f"dataset-{kind}.png", None)
        data[kind] = {"counts": built.manifest.counts}
    # both datasets' candidates in one grid: the pool stays busy until the last one ends
    with _timed(walls, "train"):
        say(f"train uni and bi (H = {', '.join(map(str, plan.hidden))})")
        swept = sweep(
            [out / "data" / k for k in ("uni", "bi")],
            [out / "models" / k for k in ("uni", "bi")],
            TrainConfig(max_epochs=plan.max_epochs),
            hidden=plan.hidden,
            progress=progress,
            jobs=0,
        )
        if swept.lost:
            raise next(iter(swept.lost.values()))
        for kind, report in zip(("uni", "bi"), swept.reports, strict=True):
            data[kind]["report"] = report
    with _timed(walls, "calibrate-pwm"):
        say("calibrate-pwm")
        cal_report, cal_stats = calibrate(
            twin(900), CalibrationConfig(), out / "raw" / "calibration.mcap"
        )
        stopped_by_signal(cal_stats)
        if cal_report is None:
            raise RuntimeError(f"the calibration session ended {cal_stats.ended}")
        cal_path = cal_report.calibration.save(out / "calibration.json")
        plot_calibration(cal_report, out / "calibration.png")
    runs = {}
    bundles = {}
    for kind in ("uni", "bi"):
        with _timed(walls, f"deploy + run {kind}"):
            say(f"deploy {kind}")
            dep = deploy(out / "models" / kind, cal_path, out / "bundles" / kind)
            data[kind]["parity"] = dep.parity_max_rad
            bundles[kind] = b = load_bundle(out / "bundles" / kind)
            for name in (f"{kind}-low", f"{kind}-high"):
                say(f"run {name}")
                loop = (b.estimator, b.calibration, parse_trajectory(name), b.controller)
                runs[name] = _run(out, name, twin(500), *loop, run_s=plan.run_s)
    seg_runs: dict[tuple[str, str], RunResult] = {}
    seg_est: SegmentEstimate | None = None
    if segments == 2:
        with _timed(walls, "2 segments"):
            seg_runs = run_segments(out, cal_report.calibration, plan.run_s, say, plant_cfg)
        with _timed(walls, "2 segments on the estimator"):
            seg_est = run_segments_estimated(out, cal_path, plan, say, progress, plant_cfg)
    grav_runs: dict[tuple[str, str, str], RunResult] = {}
    if plant == "rod" and gravity:
        with _timed(walls, "rod under gravity"):
            grav_runs = run_gravity(out, bundles, plan.run_s, say)
    if plant == "rod":
        say("rod shapes")
        plot_rod_shapes(rod_snapshots(TwinConfig(plant=plant_cfg)), out / "rod-shape.png")
    walls["total"] = time.monotonic() - t0
    # Read last, so that the run it names may still be going when this one starts.
    earlier = _read_beside(beside)
    path = write_report(
        out,
        plan,
        quick,
        data,
        cal_report,
        runs,
        walls,
        plant,
        earlier,
        seg_runs,
        seg_est,
        grav_runs,
    )
    if real:
        add_real_data(path, list(realdata), real)
    return path


def add_real_data(report: Path, folders: list[Path], table: list[str]) -> None:
    """Append the real-data section to ``report``: the table of :func:`model_table`, read
    from ``folders`` (trained by ``make realdata``, not in this run: the report says so)."""
    lines = [
        "",
        "## Real data (beside the twin's)",
        "",
        "Read from "
        + ", ".join(f"`{f}`" for f in folders)
        + ' (`make realdata`: the juneduke arm-model recordings, docs/training.md "Real '
        'data"), not trained in this run. Test RMSE in degrees; each seed is one ensemble '
        "member, scored alone.",
        "",
        *table,
    ]
    with report.open("a") as f:
        f.write("\n".join(lines) + "\n")


def rod_snapshots(
    cfg: TwinConfig, instants_s: tuple[float, ...] = (0.1, 0.3, 1.5, 3.15, 3.3, 5.0)
) -> list[tuple[float, Any]]:
    """The rod's centre line at ``instants_s`` of a step sequence (full A for 3 s, then full B):
    rising, settled, reversing, settled the other way. Each entry: (t, points (N + 2, 2))."""
    from skinlearn.sim.rod import RodTwin

    switch_ns = 3_000_000_000
    rod = RodTwin(cfg)
    rod.set_duty(1.0, 0.0)
    shots = []
    for t in instants_s:
        t_ns = round(t * 1e9)
        if t_ns > switch_ns >= rod.t_ns:
            rod.advance(switch_ns)
            rod.set_duty(0.0, 1.0)
        rod.advance(t_ns)
        shots.append((t, rod.rod.shape()))
    return shots


def _read_beside(path: Path | None) -> dict[str, Any]:
    """An earlier run's report.json (empty without one)."""
    if path is None:
        return {}
    try:
        return {**json.loads(Path(path).read_text()), "path": str(path)}
    except FileNotFoundError as e:
        raise FileNotFoundError(f"--beside {path}: no such file (run `make demo` first)") from e
    except json.JSONDecodeError as e:
        raise ConfigError(f"--beside {path}: not a demo report.json ({e})") from e


# The rod's uniform-bend mode has the twin segment's K and D (EI = K L, τ_d = D/K).
K_EQ = TwinConfig().segment.stiffness_nm_per_rad
D_EQ = TwinConfig().segment.damping_nms_per_rad


def segments_section(seg_runs: dict[tuple[str, str], RunResult], run_s: float) -> list[str]:
    """The report's two-segment section: per segment tracking RMSE against motion capture
    beside the paper's single-segment figure, saturation, Θ̂'s range."""
    lines = [
        "",
        "## Two segments (closed on motion capture)",
        "",
        f"A 2-segment twin (each segment the one above), {run_s:g} s per run at 85 Hz, each "
        "preset on both segments (segment 2 a quarter period later) and the s-bend; the loop "
        "is closed on the ring bodies' motion capture (the law alone, without an estimator's "
        "error), so only tracking is compared with the paper's single-segment figures. Hanging, "
        "the model carries gravity; Θ̂ starts from the nominal mass (docs/control.md).",
        "",
        "| mounting | trajectory | paper (1 segment) | segment 1 | segment 2 | saturated "
        "| Θ̂ m·L² range (seg 1, seg 2) |",
        "|---|---|---|---|---|---|---|",
    ]
    for (mounting, name), r in seg_runs.items():
        paper = PAPER_RMSE_DEG.get(name)
        s1, s2 = r.segments
        lines.append(
            f"| {mounting} | {name} | {f'{paper[0]}°' if paper else '—'} | "
            f"{_f(s1.rmse_tracking_mocap_deg)}° | {_f(s2.rmse_tracking_mocap_deg)}° | "
            f"{100 * r.saturated_fraction:.1f} % | {_masses(r)} |"
        )
    lines += ["", *_segment_figures("n2", seg_runs)]
    return lines


def estimated_section(est: SegmentEstimate, run_s: float) -> list[str]:
    """The report's section of the two-segment runs closed on the two-output skin estimator:
    its dataset and training figures (each output beside the per-segment models), then per
    run and segment tracking and closed-loop estimation RMSE against motion capture beside
    the paper's single-segment figures, and Θ̂'s range."""
    m = est.report.chosen.metrics
    split = "test" if m.get("test_rmse_deg") is not None else "beta"
    own = m.get(f"{split}_rmse_deg_per_output") or {}
    alone = {r["target"]: r for r in m.get("per_segment_baseline", [])}
    c = est.counts
    lines = [
        "",
        "## Two segments (closed on one skin estimator with two outputs)",
        "",
        f"A 2-segment bi set on {'the rod plant' if est.plant == 'rod' else 'the twin'} "
        "(one pattern per segment, both mountings): "
        f"{sum(c.values()):,} points (train {c.get('train', 0):,}, α {c.get('alpha', 0):,}, "
        f"β {c.get('beta', 0):,}, test {c.get('test', 0):,}); one LSTM, H = "
        f"{est.report.chosen.config.hidden}, eight inputs (four duties, four skins) and two "
        f"outputs, exported to one ONNX step (parity {est.parity_rad:.1e} rad); beside it "
        "each segment's own single-output LSTM of the same size (its two duties and two "
        f"skins). {split} RMSE:",
        "",
        "| segment | one model, 2 outputs | per-segment model | paper (1 segment, bi) |",
        "|---|---|---|---|",
    ]
    for i, (name, v) in enumerate(own.items(), start=1):
        base = alone.get(name, {}).get(f"{split}_rmse_deg")
        lines.append(
            f"| {i} | {_f(v, 3)}° | {_f(base, 3) if base is not None else '—'}° | "
            f"{PAPER['bi']['test_rmse']}° |"
        )
    lines += [
        "",
        f"{run_s:g} s per run at 85 Hz after the bundle's warm-up, the loop closed on the "
        "estimate (not on motion capture); tracking and estimation RMSE against motion capture "
        "per segment:",
        "",
        "| mounting | trajectory | paper tracking / estimation | segment 1 | segment 2 | "
        "saturated | Θ̂ m·L² range (seg 1, seg 2) | Θ̂ bounded |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for (mounting, name), r in est.runs.items():
        paper = PAPER_RMSE_DEG.get(name)
        cells = " | ".join(
            f"{_f(s.rmse_tracking_mocap_deg)}° / {_f(s.rmse_estimation_mocap_deg)}°"
            for s in r.segments
        )
        bounded = all(math.isfinite(x) for x in (*r.theta_min, *r.theta_max))
        lines.append(
            f"| {mounting} | {name} | {f'{paper[0]}° / {paper[1]}°' if paper else '—'} | "
            f"{cells} | {100 * r.saturated_fraction:.1f} % | {_masses(r)} | "
            f"{'yes' if bounded else 'NO'} |"
        )
    lines += ["", *_segment_figures("n2est", est.runs)]
    return lines


def _f(x: float, digits: int = 2) -> str:
    return "—" if x is None or (isinstance(x, float) and math.isnan(x)) else f"{x:.{digits}f}"


def gravity_section(grav_runs: dict[tuple[str, str, str], RunResult], run_s: float) -> list[str]:
    """The report's rod-under-gravity section: per mounting and trajectory, tracking and
    estimation RMSE of the PCC law without and with gravity in its model, saturation, Θ̂."""
    wheres = list(dict.fromkeys(w for w, _, _ in grav_runs))
    sags = {_mount_label(m, t): rod_sag_deg(m, t) for m, t in GRAVITY_MOUNTS}
    lines = [
        "",
        "## The rod under gravity",
        "",
        f"The rod plant with gravity in its bending plane, {run_s:g} s per run, the skins' "
        "estimators above (trained on the table): the single-segment PCC law as deployed "
        "(no gravity in its model) and the same law given the mounting (a gravity column in "
        "its regressor, docs/control.md). Vented, gravity alone bends the rod to "
        + ", ".join(f"{round(sags[w], 2) + 0.0:.2f}° {w}" for w in wheres)  # no "-0.00"
        + ": hanging it only stiffens the rod (the table law's K̂ absorbs it); the level "
        "cantilever sags toward B by a moment the table law can only fight with its error "
        "term.",
        "",
        "| mounting | trajectory | paper: tracking / estimation | law | tracking | estimation "
        "| saturated | K̂ range | D̂ range |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for (where, name, law), r in grav_runs.items():
        pt, pe = PAPER_RMSE_DEG[name]
        lines.append(
            f"| {where} | {name} | {pt}° / {pe}° | {law} | {_f(r.rmse_tracking_mocap_deg)}° | "
            f"{_f(r.rmse_estimation_mocap_deg)}° | {100 * r.saturated_fraction:.1f} % | "
            f"{r.theta_min[1]:.2f}…{r.theta_max[1]:.2f} | {r.theta_min[2]:.2f}…"
            f"{r.theta_max[2]:.2f} |"
        )
    return lines


def _rmse(r: RunResult) -> dict[str, float]:
    """A run's tracking and estimation RMSE against motion capture, for report.json."""
    return {
        "tracking_deg": r.rmse_tracking_mocap_deg,
        "estimation_deg": r.rmse_estimation_mocap_deg,
    }


def _theta(r: RunResult) -> dict[str, list[float]]:
    return {"theta_min": list(r.theta_min), "theta_max": list(r.theta_max)}


def _masses(r: RunResult) -> str:
    """The m·L² range of each of two segments' Θ̂ (a report cell)."""
    return ", ".join(f"{r.theta_min[i]:.2g}…{r.theta_max[i]:.2g}" for i in (0, 3))


def _segment_figures(prefix: str, runs: Iterable[tuple[str, str]]) -> list[str]:
    """Both segments' tracking figures of each (mounting, trajectory) run."""
    return [
        " ".join(f"![{m} {n}](runs/{prefix}-{m}-{n}-seg{i}-tracking.png)" for i in (1, 2))
        for m, n in runs
    ]


def write_report(
    out: Path,
    plan: DemoPlan,
    quick: bool,
    data: dict[str, Any],
    cal_report: Any,
    runs: dict[str, Any],
    walls: dict[str, float],
    plant: str = "pcc",
    earlier: dict[str, Any] | None = None,
    seg_runs: dict[tuple[str, str], RunResult] | None = None,
    seg_est: SegmentEstimate | None = None,
    grav_runs: dict[tuple[str, str, str], RunResult] | None = None,
) -> Path:
    earlier = earlier or {}
    col = " earlier run |" if earlier else ""  # the header cell of each column from earlier
    on = "the MuJoCo rod plant" if plant == "rod" else "the digital twin"
    lines = [f"# skinlearn on {on}: the paper's results beside ours", ""]
    lines += [
        f"{'Quick smoke run (QUICK=1): smaller than the paper. ' if quick else ''}"
        f"Closed-loop runs of {plan.run_s:g} s. "
        f"Produced by `make demo{' PLANT=rod' if plant == 'rod' else ''}` in "
        f"{walls['total'] / 60:.1f} min; every number below was measured in this run"
        + (
            f", except the column 'earlier run', read from {earlier['path']} "
            f"(plant: {earlier.get('plant', 'pcc')})."
            if earlier
            else "."
        ),
        "",
    ]
    lines += [
        "## Datasets",
        "",
        "| | paper uni | ours uni | paper bi | ours bi |",
        "|---|---|---|---|---|",
    ]
    rows = {
        "points": "points",
        "train": "training",
        "alpha": "α-validation",
        "beta": "β-validation",
    }
    for key, label in rows.items():
        splits = ("train", "alpha", "beta") if key == "points" else (key,)  # points: all three
        ours = {k: sum(data[k]["counts"].get(s, 0) for s in splits) for k in ("uni", "bi")}
        lines.append(
            f"| {label} | {PAPER['uni'][key]:,} | {ours['uni']:,} | "
            f"{PAPER['bi'][key]:,} | {ours['bi']:,} |"
        )
    lines += [
        "",
        "![uni dataset](dataset-uni.png)",
        "",
        "## Estimation (held-out test session)",
        "",
        "| | paper | ours: LSTM | H chosen | static polynomial | lagged ridge |" + col,
        "|---|---|---|---|---|---|" + ("---|" if earlier else ""),
    ]
    for kind in ("uni", "bi"):
        r = data[kind]["report"]
        m = r.chosen.metrics
        base = {b.name: b.test_rmse_deg for b in r.baselines}
        then = earlier.get("estimation_deg", {}).get(kind, math.nan)
        lines.append(
            f"| {kind} | {PAPER[kind]['test_rmse']}° (H = 30) | "
            f"{_f(m['test_rmse_deg'], 3)}° | {r.chosen.config.hidden} | "
            f"{_f(base.get('static polynomial', math.nan), 3)}° | "
            f"{_f(base.get('lagged ridge (NARX)', math.nan), 3)}° |"
            + (f" {_f(then, 3)}° |" if earlier else "")
        )
    lines += [
        "",
        "β RMSE by hidden size: "
        + "; ".join(
            f"{k}: "
            + ", ".join(
                f"H={h} {v:.3f}°"
                for h, v in data[k]["report"].chosen.metrics.get("candidates", {}).items()
            )
            for k in ("uni", "bi")
        ),
        "",
        "![uni prediction](models/uni/prediction.png)",
        "![bi dataset](dataset-bi.png)",
        "![bi prediction](models/bi/prediction.png)",
        "",
        "## Calibration",
        "",
    ]
    cal = cal_report.calibration
    lines += [
        f"Damping D = {cal.damping_nms_per_rad.value:.3f} ± "
        f"{cal.damping_nms_per_rad.std:.3f} Nms/rad (paper 0.2), K = "
        f"{cal.stiffness_nm_per_rad.value:.3f} Nm/rad (nominal 1); cubic residual max "
        + ", ".join(
            f"{n} {100 * m.residual_max_fraction:.2f} %" for n, m in cal.compartments.items()
        )
        + " of range."
        + (
            f" The rod's equivalent stiffness EI/L = {K_EQ:.3f} Nm/rad and damping "
            f"τ_d·EI/L = {D_EQ:.3f} Nms/rad (its uniform-bend mode)."
            if plant == "rod"
            else ""
        ),
        "",
        "![PWM vs torque](calibration.png)",
        "",
        "## Tracking (closed loop, estimate only)",
        "",
        f"| trajectory | tracking RMSE paper | ours |{col} estimation RMSE paper | ours |{col}",
        "|---|---|---|---|---|" + ("---|---|" if earlier else ""),
    ]
    for name, (pt, pe) in PAPER_RMSE_DEG.items():
        r, e = runs[name], earlier.get("runs", {}).get(name, {})
        then_t = f" {_f(e.get('tracking_deg', math.nan))}° |" if earlier else ""
        then_e = f" {_f(e.get('estimation_deg', math.nan))}° |" if earlier else ""
        lines.append(
            f"| {name} | {pt}° | {_f(r.rmse_tracking_mocap_deg)}° |{then_t} {pe}° | "
            f"{_f(r.rmse_estimation_mocap_deg)}° |{then_e}"
        )
    lines += (
        [""]
        + [f"![{n}](runs/{n}-tracking.png) ![{n} error](runs/{n}-error.png)" for n in runs]
        + ["", "Adapted parameters Θ̂ = [m·L², K, D] over each run:", ""]
        + [f"![{n} parameters](runs/{n}-params.png)" for n in runs]
    )
    if seg_runs:
        lines += segments_section(seg_runs, plan.run_s)
    if seg_est is not None:
        lines += estimated_section(seg_est, plan.run_s)
    if grav_runs:
        lines += gravity_section(grav_runs, plan.run_s)
    if plant == "rod":
        lines += [
            "",
            "## The rod's shape",
            "",
            "The rod (solid) against the constant-curvature arc of the same tip angle (dashed) "
            "while it fills A, settles, reverses to B: the chamber's width profile bends the "
            "middle more than the ends.",
            "",
            "![rod shape](rod-shape.png)",
        ]
    lines += ["", "## Wall time", "", "| step | s |", "|---|---|"]
    lines += [f"| {k} | {v:.1f} |" for k, v in walls.items()]
    path = out / "report.md"
    path.write_text("\n".join(lines) + "\n")
    (out / "report.json").write_text(
        json.dumps(
            {
                "plant": plant,
                "walls_s": walls,
                "estimation_deg": {
                    k: data[k]["report"].chosen.metrics["test_rmse_deg"] for k in ("uni", "bi")
                },
                "calibration": {
                    "stiffness_nm_per_rad": cal.stiffness_nm_per_rad.value,
                    "damping_nms_per_rad": cal.damping_nms_per_rad.value,
                },
                "runs": {n: _rmse(r) for n, r in runs.items()},
                "segments": {
                    f"{m}/{n}": [s.rmse_tracking_mocap_deg for s in r.segments]
                    for (m, n), r in (seg_runs or {}).items()
                },
                "segments_estimated": {
                    f"{m}/{n}": {
                        "tracking_deg": [s.rmse_tracking_mocap_deg for s in r.segments],
                        "estimation_deg": [s.rmse_estimation_mocap_deg for s in r.segments],
                        **_theta(r),
                    }
                    for (m, n), r in (seg_est.runs if seg_est else {}).items()
                },
                "gravity": {
                    f"{w}/{n}/{law}": {**_rmse(r), "saturated": r.saturated_fraction, **_theta(r)}
                    for (w, n, law), r in (grav_runs or {}).items()
                },
            },
            indent=2,
        )
    )
    return path

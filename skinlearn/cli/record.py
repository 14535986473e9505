"""``skinlearn record`` and ``skinlearn inspect``: sessions into MCAP, and back out."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path
from typing import Annotated

import typer
from rich.markup import escape
from rich.table import Table

from skinlearn.cli.common import (
    JsonOpt,
    LiveOpt,
    NatNetOpt,
    OverwriteOpt,
    RigOpt,
    SeedOpt,
    SkinPortOpt,
    ValvePortOpt,
    check_out,
    console,
    console_err,
    field_number,
    kv_table,
    live_server,
    print_json,
    session_progress,
    session_rig,
    stamped,
)
from skinlearn.config import dumps_toml
from skinlearn.record.patterns import (
    PAPER_DURATION_S,
    PAPER_RATE_HZ,
    PatternConfig,
    Schedule,
    SegmentSchedules,
    from_csv,
    generate,
    generate_segments,
)
from skinlearn.record.session import SessionConfig, SessionFault, SessionStats, record
from skinlearn.rig.open import open_rig

P = PatternConfig  # the defaults and ranges of the pattern flags


# record's pattern options and the PatternConfig field each sets
PATTERN_OPTIONS = {
    "level_min": "level_min",
    "level_max": "level_max",
    "hold_min": "hold_min_s",
    "hold_max": "hold_max_s",
    "switch_min": "rate_min_hz",
    "switch_max": "rate_max_hz",
    "levels": "levels",
}
# PatternConfig's fields as record's options name them
FLAGS = {"duration_s": "--duration"} | {
    field: "--" + option.replace("_", "-")
    for option, field in PATTERN_OPTIONS.items()
    if option != field
}


def _schedule(
    pattern: str, duration: float | None, seed: int, warmup: bool, **params: float
) -> tuple[Schedule, dict[str, object]]:
    if pattern.endswith(".csv"):
        return from_csv(pattern), {"pattern": pattern}
    if pattern not in PAPER_RATE_HZ:
        raise typer.BadParameter("expected uni, bi, steps or a FILE.csv", param_hint="--pattern")
    if pattern == "steps":  # holds for --hold-max; --hold-min is uni's alone
        params["hold_min_s"] = min(params["hold_min_s"], params["hold_max_s"])
    try:
        cfg = PatternConfig(
            kind=pattern,  # type: ignore[arg-type]
            duration_s=duration if duration is not None else PAPER_DURATION_S[pattern],
            seed=seed,
            warmup=warmup,
            **params,  # type: ignore[arg-type]
        )
    except ValueError as e:
        message = str(e)
        for field, flag in FLAGS.items():  # the user typed flags, not field names
            message = message.replace(field, flag)
        raise typer.BadParameter(message) from e
    return generate(cfg), {"pattern": dataclasses.asdict(cfg)}


def stats_table(stats: SessionStats, title: str) -> Table:
    return kv_table(
        escape(title),
        [
            ("ended", escape(stats.ended + (f": {stats.fault}" if stats.fault else ""))),
            ("ticks", f"{stats.ticks} of {stats.planned_ticks}"),
            ("duration", f"{stats.elapsed_s:.2f} s (wall {stats.wall_s:.1f} s)"),
            ("achieved rate", f"{stats.achieved_rate_hz:.3f} Hz"),
            ("late ticks (> 2 ms)", f"{stats.late_ticks}"),
            ("tick lateness p99 / max", f"{stats.late_p99_ms:.3f} / {stats.late_max_ms:.3f} ms"),
            ("skin frames", f"{stats.skin_frames}"),
            ("skin frames lost", f"{stats.skin_lost} (board resets: {stats.skin_resets})"),
            ("mocap frames", f"{stats.mocap_frames} (gaps: {stats.mocap_gaps})"),
            ("mocap tracking lost", f"{stats.mocap_tracking_lost} frames"),
            ("messages written", f"{stats.messages}"),
            ("vent", escape(stats.vent)),
        ],
    )


def record_cmd(
    pattern: Annotated[
        str, typer.Option(help="uni, bi, steps, or a CSV schedule (t_s, duty_a, duty_b).")
    ] = "uni",
    rate: Annotated[
        float | None,
        field_number(
            SessionConfig,
            "rate_hz",
            "Tick rate in Hz (default: "
            + ", ".join(f"{r:g} {k}" for k, r in PAPER_RATE_HZ.items())
            + ").",
        ),
    ] = None,
    duration: Annotated[
        float | None,
        field_number(
            PatternConfig,
            "duration_s",
            "Seconds of pattern after the warm-up (default: "
            f"{PAPER_DURATION_S['uni']:g} uni → 150 s in all; {PAPER_DURATION_S['bi']:g} bi "
            "→ 7 sessions make 30 min).",
        ),
    ] = None,
    seed: SeedOpt = None,
    out: Annotated[
        Path | None,
        typer.Option(help="MCAP file (default: data/raw/<time>-<pattern>-s<seed>.mcap)."),
    ] = None,
    overwrite: OverwriteOpt = False,
    rig: RigOpt = "sim",
    skin_port: SkinPortOpt = None,
    valve_port: ValvePortOpt = None,
    natnet_server: NatNetOpt = None,
    warmup: Annotated[
        bool, typer.Option(help="Two inflate/deflate cycles of each compartment first.")
    ] = P.warmup,
    notes: Annotated[str, typer.Option(help="Operator notes stored in the file.")] = "",
    level_min: Annotated[
        float, field_number(P, "level_min", "Lowest random PWM level.")
    ] = P.level_min,
    level_max: Annotated[
        float, field_number(P, "level_max", "Highest random PWM level.")
    ] = P.level_max,
    hold_min: Annotated[
        float, field_number(P, "hold_min_s", "uni: shortest hold, s.")
    ] = P.hold_min_s,
    hold_max: Annotated[
        float, field_number(P, "hold_max_s", "uni: longest hold, s (steps: hold).")
    ] = P.hold_max_s,
    levels: Annotated[
        int,
        field_number(
            P, "levels", "steps: evenly spaced levels from --level-min to --level-max, in turn."
        ),
    ] = P.levels,
    switch_min: Annotated[
        float, field_number(P, "rate_min_hz", "bi: lowest switching rate, Hz.")
    ] = P.rate_min_hz,
    switch_max: Annotated[
        float, field_number(P, "rate_max_hz", "bi: highest switching rate, Hz.")
    ] = P.rate_max_hz,
    live: LiveOpt = None,
) -> None:
    """Record a random-actuation session (the paper's training data) into one MCAP file."""
    given = locals()  # the options
    params = {field: given[option] for option, field in PATTERN_OPTIONS.items()}
    pattern_seed = 0 if seed is None else seed
    schedule, pattern_meta = _schedule(pattern, duration, pattern_seed, warmup, **params)
    rate_hz = rate if rate is not None else PAPER_RATE_HZ.get(pattern, SessionConfig.rate_hz)
    rig_cfg, rig_meta = session_rig(rig, skin_port, valve_port, natnet_server, seed, live)
    if out is None:
        stem = Path(pattern).stem if pattern.endswith(".csv") else pattern
        out = stamped("data/raw", f"{stem}-s{pattern_seed}.mcap")
    check_out(out, overwrite)
    the_rig = open_rig(rig_cfg)
    n_comp = len(the_rig.info.compartments)
    actuation: Schedule | SegmentSchedules = schedule
    if n_comp > 2 and not pattern.endswith(".csv"):  # n segments: one pattern per segment
        cfg_n = PatternConfig(**pattern_meta["pattern"])  # type: ignore[arg-type]
        actuation = generate_segments(cfg_n, n_comp // 2)
    attachments = {"rig.toml": ("application/toml", dumps_toml(rig_cfg).encode())}
    meta: dict[str, object] = {**pattern_meta, "seed": pattern_seed, **rig_meta}
    cfg = SessionConfig(rate_hz=rate_hz, notes=notes)
    console.print(
        escape(
            f"recording {schedule.duration_s:.0f} s at {rate_hz:g} Hz "
            f"from {the_rig.info.description or the_rig.info.kind} → {out}"
        )
    )
    with live_server(live, console) as server, session_progress(console) as progress:
        task = progress.add_task("rec", total=schedule.duration_s, phase="recording", figures="")

        def show(st: SessionStats) -> None:
            progress.update(
                task,
                completed=st.elapsed_s,
                figures=f"{st.achieved_rate_hz:6.2f} Hz  late {st.late_ticks}  "
                f"skin lost {st.skin_lost}  tracking lost {st.mocap_tracking_lost}",
            )

        try:
            stats = record(
                the_rig, actuation, out, cfg, meta, attachments, on_progress=show, live=server
            )
        except SessionFault as e:
            progress.stop()
            console.print(stats_table(e.stats, f"session {out.name} (fault)"))
            raise
    console.print(stats_table(stats, f"session {out.name}"))
    console.print(f"wrote {escape(str(out))}")
    if stats.exit_code:  # a signal: vented, the file finished; still a failure
        console_err.print(f"interrupted by {stats.signal}: vent {escape(stats.vent)}")
        raise typer.Exit(stats.exit_code)


def inspect_cmd(
    file: Annotated[
        Path, typer.Argument(help="A session MCAP file: complete, truncated or damaged.")
    ],
    repair: Annotated[
        bool,
        typer.Option("--repair", help="Write a valid copy of a truncated or damaged file."),
    ] = False,
    out: Annotated[
        Path | None, typer.Option(help="Where --repair writes (default: FILE.repaired.mcap).")
    ] = None,
    overwrite: OverwriteOpt = False,
    as_json: JsonOpt = False,
) -> None:
    """Summarise a session file: duration, channels, rates, gaps, tracking loss, damage."""
    from skinlearn.record.inspect import read_session, report
    from skinlearn.record.inspect import repair as repair_file

    target = check_out(out or file.with_suffix(".repaired.mcap"), overwrite) if repair else None
    src = read_session(file)
    r = report(src)
    if target is not None:
        repair_file(file, target, src)
        r["repaired"] = {"file": str(target), "messages": src.message_count}
    if as_json:
        print_json(r)
        return
    state = "complete" if src.complete else f"TRUNCATED ({src.ending}); recovered what it holds"
    if src.damage:
        n_lost = r["messages"]["lost"]
        state += f", DAMAGED: {len(src.damage)} damaged record(s), "
        state += f"{'unknown' if n_lost is None else n_lost} messages lost"
    console.print(f"[bold]{escape(str(file))}[/]: {escape(state)}")
    for d in r["damage"]:
        console.print(f"  damage: {escape(d['text'])}")
    t = Table(title="channels")
    for col in ("topic", "schema", "messages", "rate [Hz]", "span [s]", "sequence gaps"):
        t.add_column(col, justify="left" if col in ("topic", "schema") else "right")
    for topic, s in r["topics"].items():
        figures = (s["messages"], f"{s['rate_hz']:.2f}", f"{s['span_s']:.2f}", s["sequence_gaps"])
        t.add_row(topic, s["schema"], *map(str, figures))
    console.print(t)
    lost, n = r["mocap_tracking_lost"], r["mocap_frames"]
    rows = [
        ("duration (ticks)", f"{r['duration_s']:.2f} s"),
        ("skin frames lost (sequence)", str(r["skin_frames_lost"])),
        ("mocap frames with tracking lost", f"{lost} ({lost / n if n else math.nan:.2%})"),
        ("events", escape(", ".join(r["events"])) or "none"),
    ]
    st = kv_table("session", rows)
    for key, value in r["metadata"].items():
        st.add_row(key, escape(str(value)))
    if r["summary"]:
        ticks, ended = r["summary"].get("ticks"), r["summary"].get("ended")
        st.add_row("recorded summary", escape(f"{ticks} ticks, ended {ended}"))
    st.add_row("attachments", escape(", ".join(r["attachments"])) or "none")
    console.print(st)
    if target is not None:
        console.print(
            f"wrote {escape(str(target))} ({src.message_count} messages, finished and indexed)"
        )

"""``skinlearn dataset``: build training tables from session files, import old ones, inspect."""

from __future__ import annotations

import dataclasses
import time
from pathlib import Path
from typing import Annotated, Any

import typer
from rich.markup import escape
from rich.progress import (
    BarColumn,
    MofNCompleteColumn,
    Progress,
    TaskID,
    TextColumn,
    TimeElapsedColumn,
)
from rich.table import Table

from skinlearn.cli.common import (
    JsonOpt,
    OverwritePngOpt,
    check_out,
    console,
    console_err,
    number,
    output_console,
    print_json,
)
from skinlearn.config import Range
from skinlearn.data.schema import Manifest

app = typer.Typer(
    help="Build, import and inspect training datasets (data/NAME/ticks.parquet + manifest).",
    no_args_is_help=True,
)

Out = Annotated[Path, typer.Option("--out", help="Dataset folder to write, e.g. data/uni.")]
Test = Annotated[
    list[str] | None,
    typer.Option(
        "--test",
        help="Hold out a whole session as the test set (session id, file or path; for an "
        "import also the session column's value).",
    ),
]
Split = Annotated[
    str,
    typer.Option(
        "--split",
        help="Train/alpha/beta shares in percent, e.g. 70/15/15; or train/alpha/beta/test of "
        "the whole recording in time order, e.g. 70/7.5/7.5/15 (the last 15 % test).",
    ),
]
Features = Annotated[
    str,
    typer.Option(
        "--features",
        help="Model inputs: auto, uni (pwm_a, skin_a), bi (pwm_a, pwm_b, skin_a, skin_b), all "
        "(every input and sensor channel), or a comma-separated list of channels.",
    ),
]
Name = Annotated[str, typer.Option("--name", help="Dataset name (default: the folder name).")]
Overwrite = Annotated[bool, typer.Option("--overwrite", help="Replace an existing dataset.")]
GAP_S = Range(0.0, 10.0, "s")
IMPORT_RATE_HZ = Range(0.0, 10000.0, "Hz", open_lo=True)
PWM_SCALE = Range(0.0, 1e6, open_lo=True)
DROP_S = Range(0.0, 3600.0, "s")

MAX_GAP_DEFAULT_S = 0.1  # = BuildSettings.max_gap_s (checked by tests/test_channels.py)
SPLIT_NAMES = {"train": "train", "alpha": "α", "beta": "β", "test": "test"}


def _warn(message: str) -> None:
    console_err.print(f"[yellow]warning:[/] {escape(message)}", highlight=False)


class _LazyProgress(Progress):
    """A progress bar over files that appears only once a build has run for a second."""

    def __init__(self) -> None:
        super().__init__(
            TextColumn("decoding"),
            BarColumn(),
            MofNCompleteColumn(),
            TextColumn("{task.description}"),
            TimeElapsedColumn(),
            console=console_err,
            transient=True,
        )
        self.t0 = time.perf_counter()
        self.files: TaskID | None = None

    def __call__(self, done: int, total: int, path: Path) -> None:
        if self.files is None:
            if time.perf_counter() - self.t0 < 1.0 or done >= total:
                return
            self.start()
            self.files = self.add_task(path.name, total=total)
        self.update(self.files, completed=done, description=path.name)
        if done >= total:
            self.stop()


def _features(m: Manifest) -> str:
    """The model inputs with their units: ``pwm_a [duty], skin_a [ADC counts]``."""
    return ", ".join(f"{f} [{m.channel(f).unit}]" for f in m.features)


def _split_summary(splits: dict[str, int]) -> str:
    return " ".join(f"{SPLIT_NAMES[s]} {splits[s]}" for s in SPLIT_NAMES if splits.get(s))


def _table(title: str, *columns: str, left: tuple[str, ...] = ("session", "splits")) -> Table:
    """A table with these columns, the ``left`` ones left-aligned and the others right."""
    table = Table(title=title)
    for col in columns:
        table.add_column(col, justify="left" if col in left else "right")
    return table


def _counts_table(counts: dict[str, int], invalid: dict[str, int], rate_hz: float) -> Table:
    table = _table("splits", "split", "ticks", "invalid", "duration", left=("split",))
    rows = [(label, counts.get(s, 0), invalid.get(s, 0)) for s, label in SPLIT_NAMES.items()]
    for label, n, bad in [*rows, ("all", sum(counts.values()), sum(invalid.values()))]:
        table.add_row(label, f"{n:,}", f"{bad:,}", f"{n / rate_hz:,.1f} s")
    return table


@app.command("build")
def build_cmd(
    files: Annotated[list[Path], typer.Argument(help="Session files (.mcap) or folders of them.")],
    out: Out,
    test: Test = None,
    split: Split = "70/15/15",
    max_gap_s: Annotated[
        float, number(GAP_S, "Longest mocap gap (s) interpolated across; longer is invalid.")
    ] = MAX_GAP_DEFAULT_S,
    max_skin_age_s: Annotated[
        float, number(GAP_S, "A tick whose newest skin frame is older (s) is invalid.")
    ] = 0.1,
    keep_warmup: Annotated[bool, typer.Option(help="Keep the warm-up cycles' ticks.")] = False,
    features: Features = "auto",
    name: Name = "",
    overwrite: Overwrite = False,
) -> None:
    """Decode sessions, align every stream on the tick timeline, split, and write the dataset."""
    from skinlearn.data.build import BuildSettings, build_dataset, parse_split_arg

    fractions, test_last = parse_split_arg(split)
    settings = BuildSettings(
        max_gap_s=max_gap_s,
        max_skin_age_s=max_skin_age_s,
        fractions=fractions,
        test_last=test_last,
        test=tuple(test or ()),
        drop_warmup=not keep_warmup,
        features=features,
        name=name,
        overwrite=overwrite,
    )
    progress = _LazyProgress()
    try:
        result = build_dataset(files, out, settings, on_file=progress, on_warning=_warn)
    finally:
        progress.stop()
    cols = ("session", "ticks read", "warm-up", "rows", "invalid", "splits")
    table = _table(f"dataset {result.manifest.name}", *cols)
    for r in result.sessions:
        table.add_row(
            r.session + ("" if r.complete else " [yellow](truncated)[/]"),
            f"{r.ticks_read:,}",
            f"{r.warmup_dropped:,}",
            f"{r.rows:,}",
            f"{r.invalid:,}",
            _split_summary(r.splits),
        )
    console.print(table)
    m = result.manifest
    console.print(_counts_table(m.counts, m.settings["invalid_by_split"], m.rate_hz))
    rate = result.decoded / result.decode_s if result.decode_s > 0 else float("inf")
    console.print(
        f"decoded {result.decoded:,} messages on the build's topics ({result.messages:,} in the "
        f"files) in {result.decode_s:.2f} s: {rate:,.0f} msg/s; whole build {result.total_s:.2f} s"
    )
    console.print(escape(f"features {_features(m)} at {m.rate_hz:g} Hz; wrote {result.folder}"))


@app.command("info")
def info_cmd(
    folder: Annotated[Path, typer.Argument(help="Dataset folder, e.g. data/uni.")],
    plot: Annotated[bool, typer.Option("--plot", help="Also write a PNG of one session.")] = False,
    session: Annotated[
        str | None, typer.Option(help="Session to plot (default: the first).")
    ] = None,
    plot_out: Annotated[
        Path | None,
        typer.Option(help="PNG path (default: FOLDER/SESSION.png); implies --plot."),
    ] = None,
    overwrite: OverwritePngOpt = False,
    as_json: JsonOpt = False,
) -> None:
    """Print counts, durations, ranges and the invalid fraction; --plot draws a session."""
    from skinlearn.data.info import dataset_info, plot_session

    console = output_console(as_json)
    info = dataset_info(folder)
    m = info.manifest
    console.print(
        f"[bold]{m.name}[/]: {info.rows:,} ticks ({info.duration_s:,.1f} s) at {m.rate_hz:g} Hz "
        f"from {len(info.sessions)} sessions",
        highlight=False,
    )
    console.print(
        escape(
            f"invalid {info.invalid:,} ({100 * info.invalid_fraction:.2f} %); features "
            f"{_features(m)}; target {m.target}"
        ),
        highlight=False,
    )
    console.print(f"manifest sha256 {info.manifest_sha256}", highlight=False)
    console.print(
        _counts_table(
            {s.split: s.rows for s in info.splits},
            {s.split: s.invalid for s in info.splits},
            m.rate_hz,
        )
    )
    sessions = _table("sessions", "session", "ticks", "duration", "span", "invalid", "splits")
    for s in info.sessions:
        sessions.add_row(
            s.session,
            f"{s.rows:,}",
            f"{s.duration_s:,.1f} s",
            f"{s.start_s:.1f}–{s.end_s:.1f} s",
            f"{s.invalid:,} ({100 * s.invalid / s.rows:.1f} %)",
            _split_summary(s.splits),
        )
    console.print(sessions)
    cols = ("channel", "kind", "min", "max", "unit", "source", "missing")
    ranges = _table("channels", *cols, left=("channel", "kind", "unit", "source"))
    for r in info.ranges:
        c = m.channel(r.column)
        figures = (f"{r.low:.4g}", f"{r.high:.4g}", f"{r.missing:,}")
        if r.missing == info.rows and c.kind != "target":
            figures = ("–", "–", "absent")
        ranges.add_row(r.column, c.kind, *figures[:2], r.unit, escape(c.source), figures[2])
    console.print(ranges)
    png: Path | None = None
    if plot or plot_out is not None:
        sid = session or info.sessions[0].session
        png = plot_session(folder, check_out(plot_out or folder / f"{sid}.png", overwrite,
                                             "'--plot-out'"), sid)  # fmt: skip
        console.print(escape(f"wrote {png}"))
    if as_json:
        print_json(
            {
                **dataclasses.asdict(info),
                "duration_s": info.duration_s,
                "invalid_fraction": info.invalid_fraction,
                "plot": png,
            }
        )


def _channel_option(kind: str, example: str) -> Any:
    return typer.Option(
        f"--{kind}",
        help=f"NAME:UNIT=FIELD (repeat), e.g. {example}; FIELD may be a pattern (Angle*).",
    )


@app.command("import")
def import_cmd(
    files: Annotated[list[Path], typer.Argument(help="CSV, Parquet or MATLAB .mat tables.")],
    rate: Annotated[
        float,
        number(IMPORT_RATE_HZ, "Sampling rate of the rows (or to resample to), Hz.", "--rate"),
    ],
    out: Out,
    map_: Annotated[
        list[str] | None,
        typer.Option(
            "--map",
            help="COLUMN=FIELD (repeat, or comma-separate), e.g. pwm_a=PWM1 skin_a=Strain1 "
            "curvature_deg=Angle t_s=Time. Columns: pwm_X (duty), skin_X (ADC counts), "
            "curvature_rad, curvature_deg, t_s, session, valid.",
        ),
    ] = None,
    inputs: Annotated[list[str] | None, _channel_option("input", "bicep:mL=BicepVolume")] = None,
    sensors: Annotated[list[str] | None, _channel_option("sensor", "bicep:V=BicepOptical")] = None,
    targets: Annotated[
        list[str] | None, _channel_option("target", "curvature_rad:deg=Angle")
    ] = None,
    test: Test = None,
    split: Split = "70/15/15",
    resample: Annotated[
        bool, typer.Option("--resample", help="Interpolate irregular timestamps onto --rate.")
    ] = False,
    max_gap_s: Annotated[
        float, number(GAP_S, "With --resample: longest gap (s) interpolated across.")
    ] = MAX_GAP_DEFAULT_S,
    pwm_scale: Annotated[
        float,
        number(PWM_SCALE, "Full-scale PWM value in the source (100 for %, 255 for 8 bit)."),
    ] = 1.0,
    drop_first_s: Annotated[
        float, number(DROP_S, "Seconds to drop at the start of each session (a warm-up).")
    ] = 0.0,
    features: Features = "auto",
    name: Name = "",
    overwrite: Overwrite = False,
) -> None:
    """Bring recordings a lab already has into the dataset format, split like a build."""
    from skinlearn.data.build import parse_split_arg
    from skinlearn.data.importer import ImportSettings, import_tables, parse_channel, parse_map

    fractions, test_last = parse_split_arg(split)
    channels = tuple(
        parse_channel(kind, item)  # type: ignore[arg-type]  # one of the three kinds
        for kind, items in (("input", inputs), ("sensor", sensors), ("target", targets))
        for item in items or ()
    )
    settings = ImportSettings(
        mapping=parse_map(map_ or ()),
        rate_hz=rate,
        channels=channels,
        fractions=fractions,
        test_last=test_last,
        test=tuple(test or ()),
        pwm_scale=pwm_scale,
        drop_first_s=drop_first_s,
        resample=resample,
        max_gap_s=max_gap_s,
        features=features,
        name=name,
        overwrite=overwrite,
    )
    result = import_tables(files, out, settings)
    for w in result.warnings:
        _warn(w)
    for sid, note in result.resampled.items():
        console.print(escape(f"{sid}: {note}"), highlight=False)
    m = result.manifest
    console.print(_counts_table(m.counts, m.settings["invalid_by_split"], m.rate_hz))
    console.print(
        escape(
            f"imported {len(m.sources)} session(s); features {_features(m)}, target {m.target} "
            f"[rad] at {m.rate_hz:g} Hz; wrote {result.folder}"
        ),
        highlight=False,
    )

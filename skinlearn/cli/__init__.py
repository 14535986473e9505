"""The ``skinlearn`` command line: one module per command group, each a thin layer that checks
options, builds a config and calls one library function."""

from __future__ import annotations

import sys

import typer
from rich.markup import escape

from skinlearn import __version__
from skinlearn.cli import calibrate, dataset, deploy, doctor, mocap, record, rig, run, sim, train
from skinlearn.cli.common import KNOWN_ERRORS, console_err, live_argv

app = typer.Typer(
    name="skinlearn",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)
# In the order of the pipeline: record → dataset build → train → calibrate-pwm → deploy → run.
app.command("record")(record.record_cmd)
app.command("inspect")(record.inspect_cmd)
app.add_typer(dataset.app, name="dataset")
app.command("train")(train.train_cmd)
app.command("evaluate")(train.evaluate_cmd)
app.command("calibrate-pwm")(calibrate.calibrate_cmd)
app.command("deploy")(deploy.deploy_cmd)
app.command("run")(run.run_cmd)
# The rig: check it, emulate it, watch the mocap, look at the twin.
app.command("doctor")(doctor.doctor_cmd)
app.add_typer(rig.app, name="rig")
app.add_typer(mocap.app, name="mocap")
app.add_typer(sim.app, name="sim")
app.command("demo")(sim.demo_cmd)


def _version(value: bool) -> None:
    if value:
        typer.echo(f"skinlearn {__version__}")
        raise typer.Exit()


@app.callback()
def _root(
    version: bool = typer.Option(
        False, "--version", callback=_version, is_eager=True, help="Print the version and exit."
    ),
) -> None:
    """Learned proprioception and adaptive curvature control for a soft robot."""


def main() -> None:
    """Entry point: run the app and exit with its code. Known library errors become one line
    and exit code 1, usage errors one line and 2, Ctrl-C 130."""
    try:
        # returns a typer.Exit's code (130 for Ctrl-C)
        code = app(args=live_argv(sys.argv[1:]), standalone_mode=False)
    except KNOWN_ERRORS as e:
        console_err.print(f"[bold red]error:[/] {escape(str(e))}", highlight=False)
        sys.exit(1)
    except typer.Exit as e:
        sys.exit(e.exit_code)
    except typer.Abort:
        console_err.print("aborted")
        sys.exit(130)
    except typer.BadParameter as e:  # usage errors (typer's own copy of click): one line
        where = f"{e.ctx.command_path}: " if e.ctx is not None else ""
        console_err.print(f"{escape(where + e.format_message())}", highlight=False)
        sys.exit(e.exit_code)
    except typer.TyperException as e:
        show = getattr(e, "show", None)
        if show is None:
            raise
        show()
        sys.exit(getattr(e, "exit_code", 1))
    sys.exit(code if isinstance(code, int) else 0)

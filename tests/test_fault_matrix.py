"""The fault matrix: ``skinlearn record`` and ``skinlearn run``, the installed commands, against
``skinlearn rig emulate --fault …`` and against signals, each case checked for what a user and
the data rely on:

- the exit code: 0 where the session survived the fault, 1 (one ``error:`` line, naming the
  device where one failed, no traceback) where it did not, 130 / 143 / 129 for SIGINT / SIGTERM
  / SIGHUP;
- the file: it opens with mcap's seeking reader and holds the summary metadata — except after
  kill -9, where ``skinlearn inspect --repair`` must recover it losing at most 0.5 s;
- the vent, logged exactly when it happened: after the last tick's command, a ``/pwm`` message
  with tick -1 and zero duties and an ``/events`` record at or after it — and, where the vent
  could not be sent or was not acknowledged (vanished or frozen valve board, kill -9), no such
  ``/pwm`` message; the file says so instead (in ``/events`` or the summary's ``vent``),
  except after kill -9.

Each case is one short session (3 s of a 3 s run, faults 1.5 s after the host connects, signals
1.5 s after the file appears). Every check of a case is evaluated and the failing ones are
reported together.
"""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import time
import tomllib
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest
from mcap.reader import make_reader

pytestmark = pytest.mark.slow

ROOT = Path(__file__).resolve().parents[1]
SKINLEARN = ROOT / ".venv" / "bin" / "skinlearn"
SESSION_S = 3.0
SIGNAL_AFTER_S = 1.5
MAX_LOSS_S = 0.5


@dataclass(frozen=True)
class Case:
    """One cell: a fault of the emulator or a signal to the command, and what must follow.

    ``rc``: the exit code (negative: killed by that signal); ``device``: the rig part the error
    line names (``skin``/``valves``/``mocap``; None: no check); ``vented``: whether the file must
    log the vent (False: it must not claim one)."""

    name: str
    fault: str | None = None
    signal: signal.Signals | None = None
    rc: int = 0
    device: str | None = None
    vented: bool = True


CASES = [
    Case("mocap-stop", "mocap-stop@1.5", rc=1, device="mocap"),
    Case("mocap-nan", "mocap-nan@1.5:0.5"),
    Case("skin-drop-half", "skin-drop=0.5@1.5:0.5"),
    Case("skin-drop-all", "skin-drop@1.5", rc=1, device="skin"),
    Case("skin-vanish", "skin-vanish@1.5", rc=1, device="skin"),
    Case("valve-vanish", "valve-vanish@1.5", rc=1, device="valves", vented=False),
    Case("freeze-hiccup", "freeze@1.5:0.1"),
    Case("freeze", "freeze@1.5", rc=1, vented=False),
    Case("slow-board", "slow-board=100@1.5"),
    Case("sigint", signal=signal.SIGINT, rc=130),
    Case("sigterm", signal=signal.SIGTERM, rc=143),
    Case("sighup", signal=signal.SIGHUP, rc=129),
    Case("kill-9", signal=signal.SIGKILL, rc=-9, vented=False),
]
PLAN = [(command, case) for command in ("record", "run") for case in CASES]


@pytest.fixture(scope="module")
def bundle(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A deployed bundle whose skin watchdog allows 20 ticks (235 ms) rather than 2: the
    matrix tests how faults end a session, not the tick's real-time margin on a busy machine
    (a 16 ms scheduling stall would trip the default); a 0.1 s freeze is then a hiccup for run
    as for record (skin timeout 0.25 s), and a stopped skin stream still a fault."""
    from test_control_fixtures import make_bundle

    from skinlearn.control.config import ControllerConfig

    folder = tmp_path_factory.mktemp("bundle") / "b"
    return make_bundle(folder, cfg=ControllerConfig(watchdog_ticks=20))


def _default_sigint() -> None:
    signal.signal(signal.SIGINT, signal.SIG_DFL)  # a shell may have started us ignoring it


class Emulators:
    """Starts each case's emulator one case ahead, so its start-up overlaps the case before
    (the faults' clock only starts when the command connects)."""

    def __init__(self, root: Path) -> None:
        self.root = root
        self.started: dict[int, tuple[subprocess.Popen[bytes], Path]] = {}
        self.stopping: list[subprocess.Popen[bytes]] = []

    def _start(self, i: int) -> None:
        if i >= len(PLAN) or i in self.started:
            return
        tmp = self.root / f"emulator-{i}"
        tmp.mkdir()
        toml = tmp / "rig.toml"
        args = [str(SKINLEARN), "rig", "emulate", "--command-port", "0", "--unicast",
                "--write-rig", str(toml)]  # fmt: skip
        fault = PLAN[i][1].fault
        if fault:
            args += ["--fault", fault]
        log = (tmp / "emulator.log").open("wb")
        self.started[i] = (
            subprocess.Popen(
                args, stdout=log, stderr=subprocess.STDOUT, cwd=tmp, preexec_fn=_default_sigint
            ),
            toml,
        )

    def take(self, i: int) -> tuple[subprocess.Popen[bytes], Path]:
        self._start(i)
        em, toml = self.started.pop(i)
        self._start(i + 1)
        deadline = time.monotonic() + 60
        while not toml.exists():
            if em.poll() is not None or time.monotonic() > deadline:
                em.kill()
                pytest.fail(
                    f"the emulator did not start: {(toml.parent / 'emulator.log').read_text()}"
                )
            time.sleep(0.05)
        return em, toml

    def retire(self, em: subprocess.Popen[bytes]) -> None:
        """Ctrl-C to a case's emulator; it winds down while the next case runs."""
        if em.poll() is None:
            em.send_signal(signal.SIGINT)
        self.stopping.append(em)

    def close(self) -> None:
        for em, _ in self.started.values():
            em.kill()
        for em in [*self.stopping, *(em for em, _ in self.started.values())]:
            try:
                em.wait(timeout=10)
            except subprocess.TimeoutExpired:
                em.kill()
                em.wait()


@pytest.fixture(scope="module")
def emulators(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Emulators]:
    pool = Emulators(tmp_path_factory.mktemp("emulators"))
    yield pool
    pool.close()


def _read(path: Path) -> dict[str, Any]:
    """The file through mcap's seeking reader: messages of the topics checked, metadata."""
    with path.open("rb") as f:
        reader = make_reader(f)
        if reader.get_summary() is None:
            raise ValueError("no summary section (not finished)")
        meta = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
        topics = ["/tick", "/pwm", "/events"]
        msgs: dict[str, list[tuple[int, Any]]] = {t: [] for t in topics}
        for _, channel, message in reader.iter_messages(topics=topics):
            msgs[channel.topic].append((message.log_time, json.loads(message.data)))
    return {"meta": meta, **msgs}


def _check_vent(f: dict[str, Any], vented: bool, signalled_kill: bool) -> list[str]:
    problems = []
    pwm, events, ticks = f["/pwm"], f["/events"], f["/tick"]
    vents = [(t, p) for t, p in pwm if p["tick"] == -1]
    if not ticks:
        return ["no /tick message"]
    last_tick_ns = ticks[-1][0]
    if vented:
        if len(vents) != 1:
            problems.append(f"vent: {len(vents)} /pwm messages with tick -1, want 1")
        else:
            t_vent, p = vents[0]
            if any(d != 0 for d in p["duty"]):
                problems.append(f"vent: /pwm tick -1 has duties {p['duty']}")
            if pwm[-1][1]["tick"] != -1 or t_vent < last_tick_ns:
                problems.append("vent: /pwm tick -1 is not after the last tick's command")
            if not any(t >= t_vent for t, _ in events):
                problems.append("vent: no /events record at or after the vent")
            if "failed" in f["meta"].get("summary", {}).get("vent", ""):
                problems.append("vent: logged as sent, but the summary says it failed")
    else:
        if vents:
            problems.append(
                f"vent claimed although it could not be sent or acknowledged: /pwm tick -1 at "
                f"{(vents[0][0] - last_tick_ns) * 1e-9:+.3f} s after the last tick"
            )
        said = any("vent" in e["message"] for _, e in events[-3:]) or "failed" in f["meta"].get(
            "summary", {}
        ).get("vent", "")
        if not signalled_kill and not said:
            problems.append(
                "vent: the file does not say that the vent could not be sent (neither /events "
                "nor the summary's 'vent')"
            )
    return problems


def _expected_device(case: Case, toml: Path) -> str | None:
    if case.device is None:
        return None
    rig = tomllib.loads(toml.read_text())
    return {"skin": rig["skin"]["port"], "valves": rig["valves"]["port"], "mocap": "127.0.0.1"}[
        case.device
    ]


def _run_case(
    command: str,
    case: Case,
    tmp: Path,
    bundle: Path,
    pool: Emulators,
    index: int,
) -> list[str]:
    em, toml = pool.take(index)
    out = tmp / f"{command}.mcap"
    if command == "record":
        args = ["record", "--rig", str(toml), "--no-warmup", "--duration", str(SESSION_S)]
    else:
        args = ["run", str(bundle), "--rig", str(toml), "--trajectory", "uni-high",
                "--no-warmup", "--no-plot", "--duration", str(SESSION_S)]  # fmt: skip
    env = {**os.environ, "COLUMNS": "200", "NO_COLOR": "1"}
    killed_at_ns = 0
    try:
        proc = subprocess.Popen(
            [str(SKINLEARN), *args, "--out", str(out)],
            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=tmp, env=env,
            preexec_fn=_default_sigint,
        )  # fmt: skip
        if case.signal is not None:
            deadline = time.monotonic() + 30
            while not out.exists() and proc.poll() is None and time.monotonic() < deadline:
                time.sleep(0.02)
            time.sleep(SIGNAL_AFTER_S)
            killed_at_ns = time.monotonic_ns()
            proc.send_signal(case.signal)
        try:
            _, stderr = proc.communicate(timeout=60)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.communicate()
            return [f"{command} still running after 60 s"]
    finally:
        pool.retire(em)

    problems: list[str] = []
    if proc.returncode != case.rc:
        tail = stderr.strip().splitlines()[-1:] or ["(no stderr)"]
        problems.append(f"exit code {proc.returncode}, want {case.rc} (stderr: {tail[0]!r})")
    if case.rc >= 0:
        if "Traceback" in stderr:
            problems.append("a traceback on stderr")
        errors = [ln for ln in stderr.splitlines() if ln.startswith("error:")]
        if case.rc == 0 and errors:
            problems.append(f"error line on success: {errors[0]!r}")
        if case.rc != 0 and case.signal is None and len(errors) != 1:
            problems.append(f"{len(errors)} 'error:' lines, want 1")
        device = _expected_device(case, toml)
        if device is not None and errors and not errors[0].startswith(f"error: {device}"):
            problems.append(f"the error line does not name {device}: {errors[0]!r}")
    if not out.exists():
        return [*problems, f"no session file (stderr: {stderr.strip()[-300:]!r})"]

    if case.signal == signal.SIGKILL:
        try:
            _read(out)
            problems.append("the file of a killed recorder is finished (it cannot be)")
        except Exception:
            pass
        repaired = tmp / "repaired.mcap"
        fix = subprocess.run(
            [str(SKINLEARN), "inspect", str(out), "--repair", "--out", str(repaired)],
            capture_output=True, text=True, env=env, timeout=60,
        )  # fmt: skip
        if fix.returncode != 0:
            return [*problems, f"inspect --repair exit code {fix.returncode}: {fix.stderr!r}"]
        try:
            f = _read(repaired)
        except Exception as e:
            return [*problems, f"the repaired file does not open: {e}"]
        ticks = f["/tick"]
        lost_s = (killed_at_ns - ticks[-1][0]) * 1e-9 if ticks else math.inf
        if lost_s > MAX_LOSS_S:
            problems.append(f"repair lost {lost_s:.2f} s before the kill (at most {MAX_LOSS_S})")
        if "summary" in f["meta"]:
            problems.append("the repaired file claims a summary")
        return problems + _check_vent(f, vented=False, signalled_kill=True)

    try:
        f = _read(out)
    except Exception as e:
        return [*problems, f"the file does not open with the seeking reader: {e}"]
    if "summary" not in f["meta"]:
        problems.append("no summary metadata")
    else:
        ended = f["meta"]["summary"].get("ended", "")
        want = "completed" if case.rc == 0 else None
        if want is not None and ended != want:
            problems.append(f"summary ended {ended!r}, want {want!r}")
        if want is None and ended == "completed":
            problems.append("summary says completed although the session failed")
    ticks = f["/tick"]
    span = (ticks[-1][0] - ticks[0][0]) * 1e-9 if ticks else 0.0
    if span < (SESSION_S - 0.2 if case.rc == 0 else 1.0):
        problems.append(f"only {span:.2f} s of ticks kept")
    return problems + _check_vent(f, case.vented, signalled_kill=False)


@pytest.mark.parametrize(
    ("index", "command", "case"),
    [(i, command, case) for i, (command, case) in enumerate(PLAN)],
    ids=[f"{command}-{case.name}" for command, case in PLAN],
)
def test_fault_matrix(
    index: int, command: str, case: Case, tmp_path: Path, bundle: Path, emulators: Emulators
) -> None:
    problems = _run_case(command, case, tmp_path, bundle, emulators, index)
    assert not problems, f"{command} / {case.name}:\n  " + "\n  ".join(problems)

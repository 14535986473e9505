"""Ray for tests, on loopback only: a cluster of ``ray start`` processes, and a socket check.

Ray keeps its servers on 127.0.0.1 only for a single-node Ray (what
:mod:`skinlearn.train.backends` starts). ``ray start`` swaps 127.0.0.1 for the machine's own
address, so the nodes of :class:`LoopbackCluster` take other loopback addresses (127.0.0.2,
127.0.0.3, …): Ray then listens on every interface, but every connection stays on loopback,
which :func:`non_loopback` checks.
"""

from __future__ import annotations

import contextlib
import os
import re
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

RAY = Path(sys.executable).parent / "ray"
QUIET = {"RAY_USAGE_STATS_ENABLED": "0"}


def descendants(roots: list[int]) -> set[int]:
    """``roots`` and every process below them (from /proc)."""
    parent: dict[int, int] = {}
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            try:
                stat = (entry / "stat").read_text()
            except OSError:
                continue
            parent[int(entry.name)] = int(stat.rsplit(")", 1)[1].split()[1])
    found = set(roots)
    grew = True
    while grew:
        grew = False
        for pid, ppid in parent.items():
            if ppid in found and pid not in found:
                found.add(pid)
                grew = True
    return found


def _host(address: str) -> str:
    host = address.rsplit(":", 1)[0].strip("[]")
    return host.removeprefix("::ffff:")


def sockets(pids: set[int]) -> list[tuple[str, str, str]]:
    """(state, local, peer) of every TCP socket the processes ``pids`` hold (``ss``)."""
    out = subprocess.run(["ss", "-tanpH"], capture_output=True, text=True, check=True).stdout
    found = []
    for line in out.splitlines():
        parts = line.split()
        owners = {int(p) for p in re.findall(r"pid=(\d+)", line)}
        if len(parts) >= 5 and owners & pids:
            found.append((parts[0], parts[3], parts[4]))
    return found


def non_loopback(pids: set[int], wildcard_ok: bool) -> list[tuple[str, str, str]]:
    """The sockets of ``pids`` that are not on loopback: a connection with an end outside
    127.0.0.0/8 or ::1, or (unless ``wildcard_ok``) a server listening on every interface."""
    bad = []
    for state, local, peer in sockets(pids):
        for end in (local, peer):
            host = _host(end)
            if host in ("*", "0.0.0.0", "::"):
                if state == "LISTEN" and end is local and not wildcard_ok:
                    bad.append((state, local, peer))
                continue
            if not (host.startswith("127.") or host == "::1"):
                bad.append((state, local, peer))
    return bad


def have_ss() -> bool:
    return shutil.which("ss") is not None


def free_port(host: str) -> int:
    with socket.socket() as s:
        s.bind((host, 0))
        return int(s.getsockname()[1])


class LoopbackCluster:
    """A Ray head on 127.0.0.2 and ``workers`` worker nodes on 127.0.0.3, …, each a separate
    ``ray start --block`` process with ``cpus`` CPUs, no dashboard and no usage statistics.
    Stopped by process group (each node's processes only), never with ``ray stop``."""

    def __init__(self, workers: int = 1, cpus: int = 1) -> None:
        self.temp = Path(tempfile.mkdtemp(prefix="rk", dir="/tmp"))  # short: socket paths
        self.port = free_port("127.0.0.2")
        self.address = f"127.0.0.2:{self.port}"
        self.env = {**os.environ, **QUIET}
        self.env.pop("RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER", None)
        self.nodes: list[subprocess.Popen[bytes]] = []
        common = [f"--num-cpus={cpus}", "--block", "--disable-usage-stats"]
        self._start(
            "head",
            [
                "--head",
                "--node-ip-address=127.0.0.2",
                f"--port={self.port}",
                "--include-dashboard=false",
                f"--temp-dir={self.temp}",
                *common,
            ],
        )
        self._wait_for_nodes(1)
        for i in range(workers):
            ip = f"127.0.0.{3 + i}"
            self._start(
                f"worker{i}", [f"--address={self.address}", f"--node-ip-address={ip}", *common]
            )
            self._wait_for_nodes(2 + i)

    def _start(self, name: str, args: list[str]) -> None:
        log = (self.temp / f"{name}.log").open("wb")
        self.nodes.append(
            subprocess.Popen(
                [str(RAY), "start", *args],
                stdout=log,
                stderr=subprocess.STDOUT,
                env=self.env,
                start_new_session=True,
            )
        )

    def _wait_for_nodes(self, n: int, timeout_s: float = 90.0) -> None:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            dead = [p for p in self.nodes if p.poll() is not None]
            if dead:
                raise RuntimeError(f"a ray start exited: see {self.temp}/*.log")
            logs = [
                (self.temp / f).read_text(errors="replace")
                for f in os.listdir(self.temp)
                if f.endswith(".log")
            ]
            if sum("Ray runtime started" in t for t in logs) >= n:
                return
            time.sleep(0.5)
        raise RuntimeError(f"{n} Ray node(s) did not start in {timeout_s:.0f} s: {self.temp}")

    @property
    def pids(self) -> set[int]:
        return descendants([p.pid for p in self.nodes])

    def stop(self) -> None:
        for p in reversed(self.nodes):  # workers first, then the head
            with contextlib.suppress(ProcessLookupError):
                os.killpg(p.pid, signal.SIGTERM)
            with contextlib.suppress(subprocess.TimeoutExpired):
                p.wait(timeout=15)
            with contextlib.suppress(ProcessLookupError):  # what is left of the node's group
                os.killpg(p.pid, signal.SIGKILL)
            p.wait(timeout=15)
        shutil.rmtree(self.temp, ignore_errors=True)

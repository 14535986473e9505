"""Where a sweep's trainings run: this process, a pool of local processes, or Ray tasks.

:func:`run` takes a list of :class:`Task` (a key, a :class:`TrainConfig`, a dataset folder),
trains each with :func:`skinlearn.train.loop.train` and returns one :class:`Outcome` per task,
in the order given: the result or the error, and where it ran. A task that fails does not
stop the others (its error is in its outcome, and ``finished`` hears of it as soon as it is
known); an error of the caller's (a callback, Ctrl-C) stops them all at once. The tasks of one
call may train on different datasets: a whole grid (datasets × hidden sizes × seeds ×
learning rates, :mod:`skinlearn.train.sweep`) is one call, so Ray is started once for it.

Backends:

- ``local`` (default): ``jobs`` spawned processes on this machine (1: one after the other in
  this process, 0: one per CPU this process may use).
- ``ray``: every task is a Ray task asking for ``cfg.threads`` CPUs. Without an ``address``
  a Ray instance with ``jobs`` CPUs (0: one per CPU) is started in this process, bound to
  127.0.0.1 only, without dashboard or usage statistics, its workers at this process's
  priority (not Ray's nice 15), and stopped at the end; with one
  (``HOST:PORT`` of a head started with ``ray start --head``, or ``auto``) the tasks run on
  that cluster. Each dataset's files are put in Ray's object store once; each task unpacks
  them into a temporary folder of its node and trains from there, so nodes need no shared
  file system (skinlearn, with the same versions, must be installed on each; docs/cluster.md).

A result does not depend on the backend: every task is seeded alone and runs the same kernels
with the same thread count (tested bit for bit, on a local Ray and on two nodes).
"""

from __future__ import annotations

import math
import multiprocessing
import os
import pickle
import socket
import sys
import tempfile
import time
from collections.abc import Callable, Hashable, Sequence
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from dataclasses import astuple, dataclass, replace
from pathlib import Path
from queue import Empty
from typing import Any, Literal

from skinlearn.data.schema import MANIFEST_FILE, TABLE_FILE
from skinlearn.train import TrainError
from skinlearn.train.config import TrainConfig
from skinlearn.train.loop import Status, TrainResult, train
from skinlearn.train.sink import ProgressSink

BackendName = Literal["local", "ray"]
BACKENDS: tuple[BackendName, ...] = ("local", "ray")
Progress = Callable[[Hashable, Status], None]  # (task key, status)
Finished = Callable[["Outcome"], None]  # a task's outcome, as soon as it is known
REPORT_EVERY_S = 0.25  # a worker sends its task's progress at most this often

# Ray keeps a node on loopback only when its address is 127.0.0.1 and Ray runs as a single
# node; otherwise it swaps 127.0.0.1 for the machine's own address (by design). This variable
# turns the single-node mode on; it must be set before ray is first imported.
_RAY_SINGLE_NODE = "RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER"


@dataclass(frozen=True)
class Task:
    """One training of a sweep: ``key`` names it in progress and outcomes (hashable), ``data``
    is its dataset folder."""

    key: Hashable
    cfg: TrainConfig
    data: Path


@dataclass
class Outcome:
    """What became of one task: its result or its error, and where it ran (``where``:
    backend, host, pid, and on Ray the node's id and address; empty where unknown, e.g. a
    Ray worker that died)."""

    task: Task
    result: TrainResult | None
    error: BaseException | None
    where: dict[str, Any]

    @property
    def ok(self) -> bool:
        return self.result is not None


def run(
    tasks: Sequence[Task],
    progress: Progress | None = None,
    backend: BackendName = "local",
    jobs: int = 1,
    address: str | None = None,
    finished: Finished | None = None,
) -> list[Outcome]:
    """Train every task on its dataset folder, the largest hidden size first; one outcome per
    task, in the order given.
    ``progress(key, status)`` follows training; its last call for a task that trained has
    ``status.done``. ``finished(outcome)`` is called once per task as soon as it is over,
    trained or failed."""
    if backend not in BACKENDS:
        raise TrainError(f"backend must be one of {', '.join(BACKENDS)}, got {backend!r}")
    if jobs < 0:
        raise TrainError(f"jobs must be >= 0 (0: one per CPU), got {jobs}")
    if address is not None and backend != "ray":
        raise TrainError(f"an address ({address}) is for the ray backend only")
    if not tasks:
        return []
    # the biggest models first (longest-processing-time order): the last to start is a short one
    order = sorted(range(len(tasks)), key=lambda i: -tasks[i].cfg.hidden)
    first = [tasks[i] for i in order]
    if backend == "ray":
        done = _run_ray(first, progress, finished, jobs, address)
    elif (jobs := min(len(tasks), jobs or usable_cpus())) == 1:
        done = [_run_here(t, progress, finished) for t in first]
    else:
        done = _run_pool(first, progress, finished, jobs)
    by_task = dict(zip(order, done, strict=True))
    return [by_task[i] for i in range(len(tasks))]


def usable_cpus() -> int:
    """CPUs this process may run on (its affinity mask where the OS has one)."""
    if hasattr(os, "sched_getaffinity"):
        return len(os.sched_getaffinity(0))
    return os.cpu_count() or 1


def done_status(r: TrainResult) -> Status:
    """The last status of a finished training (``done`` set)."""
    m = r.metrics
    last = r.history[-1] if r.history else None
    return Status(
        iteration=m["iterations"],
        epoch=m["epochs"],
        alpha_rmse_deg=last.alpha_rmse_deg if last is not None else math.nan,
        best_rmse_deg=min((v.alpha_rmse_deg for v in r.history), default=math.nan),
        patience_left=last.patience_left if last is not None else 0,
        iterations_per_epoch=m["iterations_per_epoch"],
        max_iterations=m["iterations"],
        done=True,
    )


def describe(error: BaseException) -> str:
    """One line for a failed task: the first line of the error's message (its type if it
    has none)."""
    lines = [line.strip() for line in str(error).splitlines() if line.strip()]
    return lines[0][:300] if lines else type(error).__name__


def _here(backend: BackendName, **node: Any) -> dict[str, Any]:
    return {"backend": backend, "host": socket.gethostname(), "pid": os.getpid(), **node}


def _portable(error: Exception) -> Exception:
    """``error`` if it survives pickling (to cross a process boundary), else a TrainError
    with its type and message."""
    try:
        pickle.loads(pickle.dumps(error))
        return error
    except Exception:
        return TrainError(f"{type(error).__name__}: {error}")


def _train_catching(
    task: Task, report: Callable[[Status], None] | None, data: Path | None = None
) -> tuple[TrainResult | None, Exception | None]:
    """Train one task (on ``data``, a copy of its dataset, if given); an error of the task's
    own is returned, not raised."""
    try:
        return train(task.cfg, task.data if data is None else data, report), None
    except Exception as e:
        return None, _portable(e)


def _throttled(send: Callable[[Status], None]) -> Callable[[Status], None]:
    """``send`` a copy of the status at most every :data:`REPORT_EVERY_S` seconds."""
    last = 0.0

    def report(s: Status) -> None:
        nonlocal last
        now = time.monotonic()
        if now - last >= REPORT_EVERY_S:
            last = now
            send(replace(s))

    return report


# -- this process -----------------------------------------------------------------------------


def _close(outcome: Outcome, progress: Progress | None, finished: Finished | None) -> Outcome:
    """Tell the callbacks that ``outcome``'s task is over (the done status if it trained)."""
    if progress is not None and outcome.result is not None:
        progress(outcome.task.key, done_status(outcome.result))
    if finished is not None:
        finished(outcome)
    return outcome


def _run_here(task: Task, progress: Progress | None, finished: Finished | None) -> Outcome:
    report = None if progress is None else (lambda s: progress(task.key, s))
    result, error = _train_catching(task, report)
    return _close(Outcome(task, result, error, _here("local")), progress, finished)


# -- local worker processes -------------------------------------------------------------------
# Workers send their tasks' progress through one queue, handed over when each process starts
# (a multiprocessing queue cannot be passed with a task).

_worker_queue: Any = None


def _worker_init(queue: Any) -> None:
    global _worker_queue
    _worker_queue = queue


def _pool_task(
    task: Task, report: bool
) -> tuple[TrainResult | None, Exception | None, dict[str, Any]]:
    send = _throttled(lambda s: _worker_queue.put((task.key, s))) if report else None
    result, error = _train_catching(task, send)
    return result, error, _here("local")


def _run_pool(
    tasks: list[Task], progress: Progress | None, finished: Finished | None, jobs: int
) -> list[Outcome]:
    """The tasks in ``jobs`` spawned processes. Spawned workers re-import the caller's main
    module: scripts that call this need the usual ``if __name__ == "__main__":`` guard."""
    ctx = multiprocessing.get_context("spawn")  # not fork: torch's thread pools do not survive it
    queue = ctx.Queue()
    over: set[Hashable] = set()  # keys whose last status has been shown
    before = {p.pid for p in multiprocessing.active_children()}
    pool = ProcessPoolExecutor(jobs, mp_context=ctx, initializer=_worker_init, initargs=(queue,))
    outcomes: dict[int, Outcome] = {}

    def drain() -> None:
        while progress is not None:
            try:
                key, status = queue.get_nowait()
            except Empty:
                return
            if key not in over:  # a report that arrives after the result is dropped
                progress(key, status)

    try:
        futures: dict[Future[Any], int] = {
            pool.submit(_pool_task, t, progress is not None): i for i, t in enumerate(tasks)
        }
        pending = set(futures)
        while pending:
            done, pending = wait(pending, timeout=REPORT_EVERY_S, return_when=FIRST_COMPLETED)
            drain()
            for f in done:
                task = tasks[futures[f]]
                try:
                    result, error, where = f.result()
                except Exception as e:  # the worker process died, or its result did not pickle
                    result, error, where = None, e, {"backend": "local"}
                over.add(task.key)
                outcome = Outcome(task, result, error, where)
                outcomes[futures[f]] = _close(outcome, progress, finished)
        drain()
    except BaseException:
        # a running task would otherwise train on for minutes, and the interpreter waits for
        # it at exit; the executor has no public way to stop a running call, so the
        # processes started since the pool was made (its workers) are terminated
        for child in multiprocessing.active_children():
            if child.pid not in before:
                child.terminate()
        pool.shutdown(wait=False, cancel_futures=True)
        raise
    finally:
        queue.close()
    pool.shutdown()
    return [outcomes[i] for i in range(len(tasks))]


# -- Ray --------------------------------------------------------------------------------------


def _import_ray(local: bool) -> Any:
    """The ``ray`` module, imported so that a Ray started here stays on 127.0.0.1."""
    if local and "ray" not in sys.modules:
        os.environ.setdefault(_RAY_SINGLE_NODE, "0")
    os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")
    try:
        import ray
    except ImportError as e:
        raise TrainError(
            "--backend ray needs the ray package: pip install 'skinlearn[cluster]'"
        ) from e
    if local and not ray.is_initialized() and os.environ.get(_RAY_SINGLE_NODE) != "0":
        raise TrainError(
            f"ray was imported before a local Ray could be kept on 127.0.0.1: set "
            f"{_RAY_SINGLE_NODE}=0 before importing it, or give the address of a running Ray"
        )
    return ray


def _check_head(address: str, timeout_s: float = 10.0) -> None:
    """Refuse at once an ``address`` where nothing listens (Ray itself retries for minutes)."""
    if address == "auto":
        return
    host, sep, port = address.rpartition(":")
    if not sep or not host or not port.isdigit() or not 0 < int(port) < 65536:
        raise TrainError(f"--address {address}: expected HOST:PORT (or auto)")
    try:
        socket.create_connection((host.strip("[]"), int(port)), timeout=timeout_s).close()
    except OSError as e:
        raise TrainError(
            f"--address {address}: no Ray head answers there ({e.strerror or e}); start one "
            "with `ray start --head` (docs/cluster.md)"
        ) from e


def _dataset_files(data: Path) -> dict[str, bytes]:
    """The dataset files training reads, to ship through the object store (one that is
    missing is left out: the dataset reader on the worker says so, with the original path)."""
    files = {}
    for name in (MANIFEST_FILE, TABLE_FILE):
        path = data / name
        if path.is_file():
            try:
                files[name] = path.read_bytes()
            except OSError as e:
                raise TrainError(f"{path}: cannot read ({e.strerror or e})") from e
    return files


def _ray_task(
    task: Task, name: str, files: dict[str, bytes], sink: Any
) -> tuple[TrainResult | None, Exception | None, dict[str, Any]]:
    """One task on a Ray worker: the dataset unpacked into a temporary folder named like the
    original, trained there; the temporary path is put back to the original's in the result
    and in error messages by the driver (:func:`_run_ray`)."""
    import ray

    ctx = ray.get_runtime_context()
    where = _here("ray", node_id=ctx.get_node_id(), node_ip=ray.util.get_node_ip_address())
    send = _throttled(lambda s: sink.put.remote(task.key, astuple(s))) if sink is not None else None
    with tempfile.TemporaryDirectory(prefix="skinlearn-data-") as tmp:
        folder = Path(tmp) / name
        folder.mkdir()
        for file, content in files.items():
            (folder / file).write_bytes(content)
        result, error = _train_catching(task, send, folder)
    where["dataset_copy"] = str(folder)
    return result, error, where


def _restore_path(error: Exception, copy: str, original: str) -> Exception:
    """``error`` with the dataset copy's path in its message replaced by the original's."""
    text = str(error)
    if copy not in text:
        return error
    try:
        return type(error)(text.replace(copy, original))
    except Exception:
        return TrainError(text.replace(copy, original))


def _start_ray(ray: Any, tasks: list[Task], jobs: int, address: str | None) -> bool:
    """Start a local Ray or join the cluster at ``address``, unless this process already
    has one; True if it was started here (and is to be stopped at the end)."""
    if ray.is_initialized():
        return False
    common = {"include_dashboard": False, "log_to_driver": False, "logging_level": "warning"}
    if address is None:
        threads = max(t.cfg.threads for t in tasks)
        # Ray runs its workers at nice 15 (for its own daemons' sake); on a shared machine
        # that leaves the trainings the CPU other jobs do not want, where the pool's
        # processes compete at the caller's priority. A local Ray's workers keep it too.
        ray.init(num_cpus=min(len(tasks), jobs or usable_cpus()) * threads,
                 _system_config={"worker_niceness": os.nice(0)}, **common)  # fmt: skip
        return True
    try:
        ray.init(address=address, **common)
    except (ConnectionError, ValueError, RuntimeError) as e:
        raise TrainError(f"--address {address}: cannot join the Ray cluster ({e})") from e
    return True


def _run_ray(
    tasks: list[Task],
    progress: Progress | None,
    finished: Finished | None,
    jobs: int,
    address: str | None,
) -> list[Outcome]:
    if address is not None:
        _check_head(address)
    ray = _import_ray(address is None)
    started = _start_ray(ray, tasks, jobs, address)
    folders = {t.data.resolve(): t.data for t in tasks}  # each dataset once, as first given
    outcomes: dict[int, Outcome] = {}
    refs: dict[Any, int] = {}
    try:
        # each dataset's files go into the object store once; each node fetches them once
        shipped = {full: ray.put(_dataset_files(given)) for full, given in folders.items()}
        sink = ray.remote(num_cpus=0)(ProgressSink).remote() if progress is not None else None
        remote = ray.remote(_ray_task)
        for i, t in enumerate(tasks):
            full = t.data.resolve()
            ref = remote.options(num_cpus=t.cfg.threads).remote(t, full.name, shipped[full], sink)
            refs[ref] = i
        over: set[Hashable] = set()

        def drain() -> None:
            if sink is None or progress is None:
                return
            for key, fields in ray.get(sink.drain.remote()):
                if key not in over:
                    progress(key, Status(*fields))

        pending = list(refs)
        while pending:
            done, pending = ray.wait(pending, num_returns=len(pending), timeout=REPORT_EVERY_S)
            drain()
            for ref in done:
                i = refs[ref]
                task = tasks[i]
                try:
                    result, error, where = ray.get(ref)
                except Exception as e:  # the worker or its node died (Ray's own errors)
                    result, error, where = None, TrainError(describe(e)), {"backend": "ray"}
                copy = where.pop("dataset_copy", None)
                if result is not None:
                    result.metrics["dataset"] = str(task.data.resolve())
                elif error is not None and copy is not None:
                    error = _restore_path(error, copy, str(task.data))
                over.add(task.key)
                outcomes[i] = _close(Outcome(task, result, error, where), progress, finished)
    except BaseException:
        for ref, i in refs.items():
            if i not in outcomes:
                ray.cancel(ref, force=True)
        raise
    finally:
        if started:
            ray.shutdown()
    return [outcomes[i] for i in range(len(tasks))]

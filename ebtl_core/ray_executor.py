"""`ebtl study run --executor ray`: each planned run of a study is one Ray task.

The driver (this process) submits one task per planned run to a Ray cluster: an existing one
(``address``) or a local one started for the call and shut down after it. Each task opens the store
at ``db_url`` itself, claims its one item with :func:`ebtl_core.studies.claim` (the same atomic claim
the local workers use, so a Ray study, local workers and other Ray studies can share one database
and no run is trained twice) and trains it with one torch thread. A teacher's students are
submitted when the teacher's task ends; a student whose claim says "wait" (its teacher or its own
run is being trained by another process) polls until it may train or skip, up to ``wait_timeout_s``.

Results go to a server database (PostgreSQL): a SQLite file is refused when the cluster is not on
this machine, since remote workers cannot share the file. Checkpoints go to ``EBTL_ARTIFACTS``, which
is passed to the workers (on a multi-machine cluster it must name a directory every node shares).

Each task streams two messages (a Ray generator task): ``("start", reason)`` once it has claimed its
run, then its outcome, ``("done" | "skip" | "failed", reason)``; the driver reports them through
``on_event`` as they arrive. A run's failure is recorded on the run and the others go on. Ctrl-C
cancels the outstanding tasks: a run in training gets a KeyboardInterrupt, stops at its next update
boundary with a checkpoint and is marked ``interrupted`` (a killed worker leaves it ``stale``);
rerunning the study resumes it.
"""
from __future__ import annotations

import logging
import os
import signal
import sys
import threading
import time
import warnings
from pathlib import Path
from typing import Any, Callable

from ebtl_core.errors import RunError

#: hosts whose cluster runs on this machine (its workers can share a SQLite file)
LOCAL_HOSTS = ("127.0.0.1", "localhost", "::1", "[::1]")
#: how long a student waits for a teacher (or its own run) trained by another process
WAIT_TIMEOUT_S = 12 * 3600.0
#: on Ctrl-C, how long the driver waits for cancelled runs to checkpoint before it returns
CANCEL_GRACE_S = 120.0


def is_local_address(address: str | None) -> bool:
    """None, "local", "auto" (a cluster started on this machine) or a loopback host:port."""
    if address is None or not address.strip() or address.strip() in ("local", "auto"):
        return True
    addr = address.strip().removeprefix("ray://")
    host = addr.rsplit(":", 1)[0] if addr.count(":") == 1 or addr.startswith("[") else addr
    return host in LOCAL_HOSTS or host.startswith("127.")


def check_database(db_url: str, address: str | None) -> None:
    """Refuse a SQLite database for a cluster that is not on this machine (one line)."""
    from ebtl_core.store.urls import is_sqlite_url
    if is_sqlite_url(db_url) and not is_local_address(address):
        raise RunError(f"--executor ray with the cluster at {address} needs a server database (PostgreSQL) that "
                       f"every node reaches, not the SQLite file {db_url.split(':///', 1)[-1]}; pass "
                       f"--db postgresql+psycopg://..., or run without --address for a local cluster")


def _import_ray():
    try:
        import ray
    except ImportError:
        raise RunError("--executor ray needs Ray: pip install 'ebtl[ray]'") from None
    return ray


def _runtime_env(artifacts: str | None) -> dict:
    """What the workers need to see of this process: the project on PYTHONPATH (an editable install
    imports without it; a plain checkout needs it), EBTL_ARTIFACTS, one thread per BLAS pool."""
    root = str(Path(__file__).resolve().parents[1])
    path = [root, *[p for p in os.environ.get("PYTHONPATH", "").split(os.pathsep) if p and p != root]]
    env = {"PYTHONPATH": os.pathsep.join(path), "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}
    if artifacts:
        env["EBTL_ARTIFACTS"] = artifacts
    return {"env_vars": env}


def _shared_url(db_url: str) -> str:
    """``db_url`` as every worker must see it: a SQLite file by its absolute path (a worker's working
    directory is not this one's); an in-memory SQLite database, which no two processes share, is refused."""
    from ebtl_core.store.urls import absolute_url
    url = absolute_url(db_url)
    if url is None:
        raise RunError(f"--executor ray cannot use the in-memory database {db_url}: its workers are other processes; "
                       f"give --db a SQLite file or a PostgreSQL URL")
    return url


def _artifacts(db_url: str, address: str | None) -> str | None:
    """EBTL_ARTIFACTS for the workers: the user's, absolute; for a local cluster, where this process
    would put them (ebtl-artifacts/ next to the SQLite file, else ./ebtl-artifacts here), whatever the
    workers' own working directory; for a remote cluster without it, each node's own (a warning)."""
    from ebtl_core.store.urls import artifacts_base_dir
    if os.environ.get("EBTL_ARTIFACTS", "").strip() or is_local_address(address):
        return str(artifacts_base_dir(db_url))
    warnings.warn("EBTL_ARTIFACTS is not set: each Ray node keeps checkpoints in its own ./ebtl-artifacts, so a "
                  "student on another node cannot load its teacher; set it to a directory every node shares",
                  stacklevel=3)
    return None


def _one_line(exc: BaseException) -> str:
    text = f"{type(exc).__name__}: {exc}".strip()
    return (text.splitlines() or [type(exc).__name__])[0]


def train_item(item, db_url: str, device: str, wait_timeout_s: float = WAIT_TIMEOUT_S, poll_s: float = 2.0):
    """The body of one Ray task (a generator): claim ``item`` and train it. Yields ``("start", reason)``
    once it holds the run, then one final ``(outcome, reason)``: done, skip or failed."""
    import torch

    from ebtl_core.store import Store
    from ebtl_core.studies import claim

    torch.set_num_threads(1)
    deadline = time.monotonic() + wait_timeout_s
    try:
        with Store.open(db_url) as store:
            while True:
                c = claim(item, store, device)
                if c.action != "wait":
                    break
                if time.monotonic() > deadline:
                    yield ("failed", f"gave up after waiting {wait_timeout_s:.0f} s: {c.reason}")
                    return
                time.sleep(poll_s)
            if c.action == "skip":
                yield ("skip", c.reason)
                return
            yield ("start", c.reason)
            c.job.run()
    except Exception as exc:  # noqa: BLE001 - recorded on the run by the runner; the study goes on
        yield ("failed", _one_line(exc))
        return
    yield ("done", "")


def _init(ray, address: str | None, num_cpus: int | None, runtime_env: dict) -> None:
    """Connect to the cluster at ``address`` or start a local one (None or "local")."""
    os.environ.setdefault("RAY_DISABLE_USAGE_STATS", "1")
    quiet = dict(logging_level=logging.WARNING, runtime_env=runtime_env)
    if address is None or address.strip() in ("", "local"):
        ray.init(address="local", num_cpus=num_cpus or os.cpu_count() or 1, include_dashboard=False, **quiet)
        return
    try:
        ray.init(address=address.strip(), **quiet)
    except ConnectionError as exc:
        raise RunError(f"cannot reach the Ray cluster at {address}: {_one_line(exc)}") from None


def run_on_ray(study, db_url: str, address: str | None = None, device: str = "cpu",
               on_event: Callable[[str, Any, str], None] | None = None, *, num_cpus: int | None = None,
               wait_timeout_s: float = WAIT_TIMEOUT_S, poll_s: float = 2.0) -> dict[str, list[str]]:
    """Train every planned run of ``study`` that is not finished, one Ray task each, into the database
    at ``db_url``, on the cluster at ``address`` (None: a local one started for this call, with
    ``num_cpus`` CPUs, default all). Returns the item names per outcome: trained, skipped, failed."""
    check_database(db_url, address)
    db_url = _shared_url(db_url)
    ray = _import_ray()
    on_event = on_event or (lambda *a: None)
    done: dict[str, list[str]] = {"trained": [], "skipped": [], "failed": []}
    todo = _not_finished(study, db_url, done, on_event)
    if not todo:
        return done      # a rerun of a finished study starts no cluster
    handlers = _signal_handlers()
    _init(ray, address, num_cpus, _runtime_env(_artifacts(db_url, address)))
    try:
        resources = {"num_cpus": 1, "num_gpus": 1 if device.startswith("cuda") else 0}
        task = ray.remote(max_retries=0, **resources)(train_item)
        return _drive(ray, task, study, todo, done, db_url, device, on_event, wait_timeout_s, poll_s)
    finally:
        ray.shutdown()   # a local cluster stops; from an existing one this driver disconnects
        for sig, handler in handlers.items():   # ray.init leaves its own SIGTERM handler behind
            signal.signal(sig, handler)


def _signal_handlers() -> dict:
    if threading.current_thread() is not threading.main_thread():
        return {}
    handlers = {sig: signal.getsignal(sig) for sig in (signal.SIGINT, signal.SIGTERM)}
    return {sig: h for sig, h in handlers.items() if h is not None}   # None: not set from Python


def _not_finished(study, db_url: str, done: dict, on_event) -> list:
    """The items left to train; finished ones are reported as skipped here, without a task."""
    from ebtl_core.store import Store
    from ebtl_core.studies import _runs_by_hash, find_run
    todo = []
    with Store.open(db_url) as store:
        index = _runs_by_hash(store)
        for item in study.items:
            run = find_run(item, store, index)
            if run is not None and run["status"] == "finished":
                done["skipped"].append(item.name)
                on_event("skip", item, "finished")
            else:
                todo.append(item)
    return todo


def _drive(ray, task, study, todo, done, db_url, device, on_event, wait_timeout_s, poll_s) -> dict[str, list[str]]:
    pending_teachers = {id(t) for t in study.teachers} & {id(i) for i in todo}
    students: dict[int, list] = {}       # a planned teacher's id -> its students, submitted when it ends
    first = []
    for item in todo:
        t = item.teacher
        if item.kind == "transfer" and t is not None and not isinstance(t, str) and id(t) in pending_teachers:
            students.setdefault(id(t), []).append(item)
        else:
            first.append(item)
    flying: dict[Any, Any] = {}          # ObjectRefGenerator -> item

    def submit(items):
        for it in items:
            flying[task.remote(it, db_url, device, wait_timeout_s, poll_s)] = it

    def finish(item, kind: str, reason: str) -> None:
        done[{"done": "trained", "skip": "skipped"}.get(kind, "failed")].append(item.name)
        on_event(kind, item, reason)
        submit(students.pop(id(item), []))   # a teacher's students may go now (they skip if it failed)

    submit(sorted(first, key=lambda i: i.kind != "teacher"))   # teachers first
    try:
        while flying:
            ready, _ = ray.wait(list(flying), num_returns=1, timeout=poll_s)
            for gen in ready:
                item = flying[gen]
                try:
                    kind, reason = ray.get(next(gen))
                except StopIteration:
                    del flying[gen]
                    finish(item, "failed", "its Ray task ended without an outcome")
                    continue
                except ray.exceptions.RayError as exc:   # the worker died, the task was cancelled, ...
                    del flying[gen]
                    finish(item, "failed", f"Ray: {_one_line(exc)} (the run is resumable: rerun the study)")
                    continue
                if kind == "start":
                    on_event("start", item, reason)
                    continue
                del flying[gen]
                finish(item, kind, reason)
    except KeyboardInterrupt:
        _cancel(ray, list(flying))
        raise
    return done


def _cancel(ray, gens: list) -> None:
    """Ctrl-C: cancel every outstanding task (a running one gets a KeyboardInterrupt: it stops at its
    next update boundary, writes a checkpoint and marks its run interrupted) and wait a while for them
    to end; a second Ctrl-C stops waiting (runs left behind read as stale and resume on the next
    `study run`)."""
    for gen in gens:
        try:
            ray.cancel(gen)
        except Exception:  # noqa: BLE001 - it has just finished
            pass
    if not gens:
        return
    print(f"interrupted: cancelling {len(gens)} Ray task(s); waiting for the runs in training to checkpoint "
          f"(Ctrl-C again to stop waiting)", file=sys.stderr)
    deadline = time.monotonic() + CANCEL_GRACE_S
    pending = list(gens)
    try:
        while pending and time.monotonic() < deadline:
            ready, rest = ray.wait(pending, num_returns=1, timeout=2.0)
            for gen in ready:
                try:
                    kind, _ = ray.get(next(gen))
                except BaseException as exc:  # noqa: BLE001 - ended: StopIteration, TaskCancelledError, ...
                    if isinstance(exc, KeyboardInterrupt):
                        raise
                    continue
                if kind == "start":        # a message from before the cancel: still running
                    rest.append(gen)
            pending = rest
    except KeyboardInterrupt:
        pass

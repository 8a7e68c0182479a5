"""Who owns a run, and whether it is still alive: the owner's pid and host, heartbeats, the ``stale``
status of a created/running run whose heartbeat is old (or whose process on this machine is gone), and
the compare-and-swap claim that lets exactly one process take over an unfinished run."""

from __future__ import annotations

import datetime as _dt
import math
import os
import socket
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import sqlalchemy as sa

from . import models as m
from .convert import is_missing
from .errors import StoreError

DEFAULT_STALE_S = 120.0
#: Statuses a live process may be in; past the stale threshold without a heartbeat they read as 'stale'.
LIVE_STATUSES = ("created", "running")
#: The run columns that decide a created/running run's derived status (``stale``).
LIVENESS_COLUMNS = ("status", "heartbeat_at", "started_at", "created_at", "pid", "host")


def now() -> _dt.datetime:
    return _dt.datetime.now(_dt.timezone.utc)


def owner() -> dict[str, Any]:
    """The columns naming this process as a run's owner."""
    return {"pid": os.getpid(), "host": socket.gethostname()[:255]}


def stale_after_s() -> float:
    """Seconds without a heartbeat after which a running (or created) run reads as ``stale``:
    env ``EBTL_STALE_S``, else 120."""
    text = os.environ.get("EBTL_STALE_S", "").strip()
    if not text:
        return DEFAULT_STALE_S
    try:
        value = float(text)
    except ValueError:
        value = float("nan")
    if not (value > 0 and math.isfinite(value)):
        raise StoreError(f"EBTL_STALE_S={text!r} is not a positive number of seconds (default {DEFAULT_STALE_S:g})")
    return value


def pid_alive(pid: int) -> bool:
    """Whether process ``pid`` exists on this machine (a zombie counts as dead)."""
    if pid <= 0:
        return False
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    except OSError:
        return True
    try:  # Linux: a killed child not yet reaped by its parent is a zombie, as dead as it gets
        stat = Path(f"/proc/{pid}/stat").read_text()
        return stat.rsplit(")", 1)[1].split()[0] not in ("Z", "X")
    except (OSError, IndexError):
        return True




def last_sign_of_life(run: Mapping[str, Any]) -> _dt.datetime | None:
    for key in ("heartbeat_at", "started_at", "created_at"):
        value = run.get(key)
        if not is_missing(value):
            if hasattr(value, "to_pydatetime"):
                value = value.to_pydatetime()
            return value
    return None


def owner_gone(run: Mapping[str, Any]) -> bool:
    """The run's recorded owner was a process on this machine that no longer exists."""
    pid, host = run.get("pid"), run.get("host")
    if is_missing(pid) or is_missing(host) or host != socket.gethostname()[:255]:
        return False
    return not pid_alive(int(pid))


def derived_status(run: Mapping[str, Any], at: _dt.datetime, threshold_s: float) -> str:
    """A run's status as shown: its stored one, or ``stale`` for a created/running run with no sign of
    life within ``threshold_s`` of ``at`` or whose owner process is gone."""
    status = run.get("stored_status", run["status"])
    if status not in LIVE_STATUSES:
        return status
    last = last_sign_of_life(run)
    if last is None or (at - last).total_seconds() > threshold_s or owner_gone(run):
        return "stale"
    return status


class Liveness:
    """The :class:`~ebtl_core.store.Store` methods of run ownership (a part of the Store)."""

    def heartbeat(self, run_id: int, step: int) -> None:
        """Record progress: current_step = step, heartbeat_at = now."""
        with self._write(f"record heartbeat of run {run_id}") as conn:
            result = conn.execute(
                sa.update(m.runs)
                .where(m.runs.c.id == int(run_id))
                .values(current_step=int(step), heartbeat_at=now(), **owner())
            )
            if result.rowcount == 0:
                raise StoreError(f"cannot record heartbeat: no run with id {run_id}; see `ebtl list runs`")

    def live_owner(self, run: int | str | Mapping[str, Any]) -> tuple[int | None, str | None] | None:
        """(pid, host) of the process that owns ``run`` (a ref or a get_run dict, re-read here) if the
        run is created/running and alive: its heartbeat is younger than the stale threshold and, when the
        owner is on this machine, its process exists. None when nobody owns it (finished, failed,
        interrupted, stale). pid/host may be None for a run made before migration 0002."""
        ref = run["id"] if isinstance(run, Mapping) else run
        current = self.get_run(ref)
        if current["status"] not in LIVE_STATUSES:
            return None
        pid = current.get("pid")
        return (None if pid is None else int(pid), current.get("host"))

    def is_live(self, run: int | str | Mapping[str, Any]) -> bool:
        """Whether some process is (by its heartbeat) still working on ``run``; see :meth:`live_owner`."""
        return self.live_owner(run) is not None

    def require_not_live(self, run: int | str | Mapping[str, Any]) -> None:
        """Raise StoreError (one line) if ``run`` is still owned by a live process: for ``resume``."""
        held = self.live_owner(run)
        if held is None:
            return
        info = self.get_run(run["id"] if isinstance(run, Mapping) else run)
        pid, host = held
        where = f"in pid {pid} on {host}" if pid is not None else "in another process"
        verb = "still running" if info["status"] == "running" else "being started"
        raise StoreError(
            f"run {info['id']} is {verb} {where}; stop it first (it counts as stale, and can be resumed, "
            f"{stale_after_s():g} s after its last heartbeat)"
        )

    def claim_run(self, run_id: int, extend_to: int | None = None) -> bool:
        """Take over an unfinished run nobody owns (interrupted, failed, or stale/dead): in one
        compare-and-swap UPDATE on the (status, heartbeat, pid, host) just read, make this process its
        owner. Exactly one of several processes claiming the same run wins; the others get False.
        A run this process already owns counts as claimed. ``extend_to``: a finished run that stopped
        before that step (a prefix, ``train.stop_at``) may be taken over too, to continue it."""
        run = self.get_run(run_id)
        stored = run.get("stored_status", run["status"])
        mine = owner()
        if stored in LIVE_STATUSES and run.get("pid") == mine["pid"] and run.get("host") == mine["host"]:
            return True
        extending = stored == "finished" and extend_to is not None and int(run["current_step"]) < int(extend_to)
        if (stored == "finished" and not extending) or (stored in LIVE_STATUSES and run["status"] != "stale"):
            return False
        r = m.runs.c
        same = [r.id == int(run_id), r.status == stored]
        if extending:
            same.append(r.current_step == int(run["current_step"]))
        for col, value in (("heartbeat_at", run.get("heartbeat_at")), ("pid", run.get("pid")), ("host", run.get("host"))):
            same.append(r[col].is_(None) if is_missing(value) else r[col] == value)
        with self._write(f"claim run {run_id}") as conn:
            # 'created' + a fresh heartbeat: every other claimer now sees a live owner
            result = conn.execute(sa.update(m.runs).where(*same).values(status="created", heartbeat_at=now(), **mine))
        return result.rowcount == 1

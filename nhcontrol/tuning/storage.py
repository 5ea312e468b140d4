"""The study's storage: where its trials live, and the settings it was made with.

- **Storage.** Optuna's RDB storage: by default SQLite, ``DIR/study.db``; any
  SQLAlchemy URL otherwise (``postgresql://user@host/db`` for machines that
  share a study). Every trial is written there when it ends, so an interrupt
  (Ctrl-C, a kill) loses no finished trial: the trial under way is recorded
  failed (``rejected_by = interrupted``), or, after a kill, failed by the next
  run on the same host (its worker is gone, :func:`fail_stale`) or by Optuna's
  heartbeat after 3 minutes. SQLite runs under its write-ahead log: readers (a
  second worker, optuna-dashboard) do not block a writer.
- **Record.** The settings that define the cost (the loop, the draws, the
  cost, the bounds, the constraints, the sampler, :func:`settings_record`) are
  the study's user attribute ``nhcontrol``; a run whose settings differ from a
  stored study's is refused (:func:`open_study`), naming the differences, and
  the study is left as it was. A URL's password is left out of every message
  and record (:func:`redacted`).
"""

from __future__ import annotations

import json
import math
import os
from pathlib import Path

import numpy as np

from ..exceptions import ParameterError
from .common import load_optuna
from .space import SearchSpace

__all__ = ["storage_url", "open_storage", "open_study", "fail_stale", "redacted",
           "settings_record", "HEARTBEAT", "GRACE", "SQLITE_TIMEOUT"]

#: Optuna's heartbeat on RDB storage [s]: a trial silent for the grace period is failed.
HEARTBEAT, GRACE = 60, 180
#: SQLite's busy timeout [s] (several workers on one file).
SQLITE_TIMEOUT = 60.0
#: Settings keys a stored study may differ in (how the work is done, not what it computes).
_FREE = ("trials",)


# ------------------------------------------------------------------ the storage

def storage_url(storage: str | None, out) -> str | None:
    """The storage URL: ``storage``, else SQLite in ``out`` (``sqlite:///OUT/study.db``),
    else None (in memory)."""
    if storage is not None:
        if not isinstance(storage, str) or not storage.strip():
            raise ParameterError(f"storage must be a database URL (sqlite:///FILE, "
                                 f"postgresql://USER@HOST/DB), got {storage!r}")
        return storage.strip()
    if out is None:
        return None
    return f"sqlite:///{Path(out).resolve() / 'study.db'}"


def redacted(url: str | None) -> str | None:
    """``url`` without its password (as SQLAlchemy renders it); None stays None."""
    if url is None:
        return None
    try:
        from sqlalchemy.engine import make_url
        return make_url(url).render_as_string(hide_password=True)
    except Exception:  # noqa: BLE001 - not a URL SQLAlchemy reads: said when it is opened
        return url


def _sqlite_file(url: str) -> Path | None:
    if not url.startswith("sqlite:"):
        return None
    path = url.split("://", 1)[1][1:] if "://" in url else ""
    return None if path in ("", ":memory:") else Path(path.split("?", 1)[0])


def _check_sqlite_file(url: str, file: Path) -> None:
    """The SQLite file's folder exists, and the file (or, new, its folder) is writable."""
    folder = file.parent if str(file.parent) else Path(".")
    if not folder.is_dir():
        raise ParameterError(f"storage {url!r}: the folder {str(folder)!r} does not exist")
    if file.exists() and not (file.is_file() and os.access(file, os.R_OK | os.W_OK)):
        raise ParameterError(f"storage {url!r}: {str(file)!r} is not a writable file")
    if not file.exists() and not os.access(folder, os.W_OK | os.X_OK):
        raise ParameterError(f"storage {url!r}: the folder {str(folder)!r} is not writable")


def open_storage(url: str | None):
    """Optuna storage for ``url`` (None: in memory); a one-line :class:`ParameterError` if it
    cannot be opened or written.

    SQLite gets a busy timeout of :data:`SQLITE_TIMEOUT` (several workers on one
    file) and, as every RDB storage, Optuna's heartbeat.
    """
    optuna = load_optuna()
    if url is None:
        return optuna.storages.InMemoryStorage()
    file = _sqlite_file(url)
    if file is not None:
        _check_sqlite_file(url, file)
    kwargs = ({"connect_args": {"timeout": SQLITE_TIMEOUT}} if file is not None
              else {"pool_pre_ping": True})
    import warnings
    try:
        if file is not None:
            _write_ahead(file)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", optuna.exceptions.ExperimentalWarning)
            storage = optuna.storages.RDBStorage(url, engine_kwargs=kwargs,
                                                 heartbeat_interval=HEARTBEAT,
                                                 grace_period=GRACE)
    except Exception as exc:  # noqa: BLE001 - SQLAlchemy's and the driver's errors, one line
        first = (str(exc).strip().splitlines() or [type(exc).__name__])[0]
        raise ParameterError(f"cannot open storage {redacted(url)!r}: {first}") from None
    if file is not None:
        from sqlalchemy import event
        event.listen(storage.engine, "connect", _sqlite_normal)
        storage.engine.dispose()  # connections from now on are the listener's
    return storage


def _write_ahead(file: Path) -> None:
    """SQLite's write-ahead log for the study's file (kept in the file): readers (a second
    worker, optuna-dashboard) do not block a writer, and a commit is one append."""
    import sqlite3
    with sqlite3.connect(file, timeout=SQLITE_TIMEOUT) as con:
        con.execute("PRAGMA journal_mode=WAL")
    con.close()


def _sqlite_normal(dbapi_connection, _record) -> None:
    """``synchronous=NORMAL`` under the write-ahead log: a commit is on disk when the process
    ends, however it ends (a kill loses no finished trial); only a power loss can lose the
    last commits, never the file."""
    dbapi_connection.execute("PRAGMA synchronous=NORMAL")


# ------------------------------------------------------------------- the record

def settings_record(base, space: SearchSpace, settings: dict) -> dict:
    """The settings that define the study's cost (stored; compared on resume), as JSON
    keeps them: ``settings`` (the tuning's own), the loop of ``base``, the baseline gains
    and the search space."""
    loop = base.settings()
    for k in ("gains", "estimator_gains", "true", "uncertainty", "seed", "params"):
        loop.pop(k, None)
    return _jsonable({"version": 1, **settings, "loop": loop,
                      "baseline": {"gains": space.controller,
                                   "estimator_gains": space.estimator},
                      "space": space.record()})


def _jsonable(obj):
    """Settings as JSON keeps them (tuples as lists, inf as "inf"): for the comparison."""
    if isinstance(obj, dict):
        return {str(k): _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_jsonable(v) for v in obj]
    if isinstance(obj, (float, np.floating)):
        v = float(obj)
        return v if math.isfinite(v) else str(v)
    if isinstance(obj, np.integer):
        return int(obj)
    return obj


def _differences(stored: dict, wanted: dict, prefix="") -> list[str]:
    out = []
    for k in sorted(set(stored) | set(wanted)):
        if k in _FREE and not prefix:
            continue
        a, b = stored.get(k, "<absent>"), wanted.get(k, "<absent>")
        if isinstance(a, dict) and isinstance(b, dict):
            out += _differences(a, b, f"{prefix}{k}.")
        elif a != b:
            out.append(f"{prefix}{k} (stored {json.dumps(a)}, now {json.dumps(b)})")
    return out


# -------------------------------------------------------------------- the study

def open_study(storage, url, name, record, directions, sampler, baseline):
    """Create the study, or load it and check that its settings are these.

    A new study stores ``record`` and, given ``baseline`` (params), enqueues it as its
    first trial; a stored one whose record differs from ``record`` is refused.
    """
    optuna = load_optuna()
    try:
        study = optuna.create_study(storage=storage, study_name=name, sampler=sampler,
                                    directions=directions, load_if_exists=True)
    except ValueError as exc:  # directions of a stored study differ
        raise ParameterError(f"the stored study {name!r} in {redacted(url)!r} does not match "
                             f"this command: {exc}") from None
    except Exception as exc:  # noqa: BLE001 - the storage's errors (a read-only file), one line
        first = (str(exc).strip().splitlines() or [type(exc).__name__])[0]
        raise ParameterError(f"cannot use storage {redacted(url)!r}: {first}") from None
    stored = study.user_attrs.get("nhcontrol")
    if stored is None:
        if study.get_trials(deepcopy=False):
            raise ParameterError(f"the stored study {name!r} in {redacted(url)!r} was not made "
                                 f"by nhcontrol tune (it has trials and no settings); choose "
                                 f"another --study")
        study.set_user_attr("nhcontrol", record)
        if baseline is not None:
            study.enqueue_trial(baseline, user_attrs={"baseline": True})
        return study
    diff = _differences(stored, record)
    if diff:
        raise ParameterError(f"the stored study {name!r} in {redacted(url)!r} was made with "
                             f"other settings: {'; '.join(diff)}; re-run with its settings, or "
                             f"give another --study or --storage")
    return study


def fail_stale(study, worker_host: str) -> int:
    """Fail the trials left running by dead workers of this host (killed runs)."""
    optuna = load_optuna()
    n = 0
    for t in study.get_trials(deepcopy=False, states=(optuna.trial.TrialState.RUNNING,)):
        host, _, pid = str(t.user_attrs.get("worker", "")).rpartition(":")
        if host != worker_host or not pid.isdigit() or _alive(int(pid)):
            continue
        try:
            study._storage.set_trial_user_attr(t._trial_id, "rejected_by", "interrupted")
            study._storage.set_trial_user_attr(t._trial_id, "reason",
                                               f"its worker (pid {pid}) is gone")
            study.tell(t.number, state=optuna.trial.TrialState.FAIL)
            n += 1
        except Exception:  # noqa: BLE001 - another run failed it meanwhile
            continue
    return n


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True

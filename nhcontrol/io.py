"""Result files and result sets: nhcontrol replaces only what it wrote.

A **result set** is what one command writes into its output directory
``DIR`` (:func:`result_set`): the run's files and ``DIR/.nhcontrol.json``,
the manifest (:data:`MANIFEST`), which names the command, the time and every
file of the set with its size and SHA-256.

The rule: nhcontrol replaces or removes an entry of ``DIR`` only if it wrote
it and it is unchanged since, that is a regular file (not a link, not a mount
point, on the file system of ``DIR``) whose SHA-256 is the one the previous
manifest gives for its name; a manifest proves nothing else. Everything else
stays where it is, untouched: a user's files and folders, an edited result,
links, file systems mounted inside ``DIR``, files that arrive during the run.
A run that could only write its files by replacing such an entry (a folder of
yours named ``summary.json``) is refused when the set is opened, before any
work. Files of the previous set that the new one does not write (a first
run's ``animation.gif``) are removed if they are still the manifest's;
otherwise they stay and are no longer listed.

How a set is written:

- into a private folder on the file system of ``DIR``: ``DIR/.nhcontrol-tmp-XXXX``,
  locked while the run lives; for a first run ``.NAME.nhcontrol-new-XXXX`` in
  the nearest existing folder, renamed to ``DIR`` at the end, so ``DIR`` and
  its missing parents appear only then, whole;
- the commit, under a lock on ``DIR``: the targets are checked again (one
  changed during the run: the run is refused, its files dropped); a
  journal, ``DIR/.nhcontrol-commit.json`` (:data:`JOURNAL`), lists the
  renames and removals; each file is renamed into ``DIR`` (just before, its
  target is checked once more: one changed meanwhile stays, with a warning,
  and the set goes without it), the previous set's files the run does not
  write are removed (each checked just before), the new manifest is renamed
  in last, then the private folder and the journal are removed.

What a reader of ``DIR`` sees: until the journal exists, ``DIR`` as it was;
an error, Ctrl-C or a kill before then leaves it so (a killed run's private
folder is removed by the next run). During the commit, which takes
milliseconds, and after a kill within it, ``DIR`` can hold some new files
beside previous ones under the previous manifest, and the journal marks that
state; every file is whole at any time. An error or Ctrl-C within the commit
completes it at once; after a kill, the next run into ``DIR`` completes it
when it checks ``DIR`` (:func:`check_out_dir`), before anything else.

Leftovers of older versions beside ``DIR`` (``.DIR.nhcontrol-tmp-*`` and
``.DIR.nhcontrol-old-*``, from a swap of whole folders) are put back or
thinned to what is not provably a copy or their own, and a warning names
what stays.

Single files (:func:`write_json`, :func:`save_figure`, …) are each atomic too
(:func:`atomic_path`), for use outside a result set.

Adopting it in a writer that takes an output folder takes a few lines::

    with result_set(out, command="analyze", names=["analysis.json", "poles.png"]) as rs:
        write_json(report, rs.file("analysis.json"))
        save_figure(fig, rs.file("poles.png"))
    return rs.paths            # the final paths, DIR/analysis.json, ...
"""

from __future__ import annotations

import ctypes
import errno
import glob
import hashlib
import json
import math
import os
import re
import secrets
import shutil
import signal
import stat
import sys
import time
import warnings
from contextlib import contextmanager, suppress
from pathlib import Path

import numpy as np

__all__ = ["atomic_path", "result_set", "ResultSet", "check_out_dir", "read_manifest", "proven",
           "write_text", "write_json", "write_csv", "write_response_csv", "save_figure",
           "MANIFEST", "JOURNAL"]

#: The manifest of a result set, renamed into it last.
MANIFEST = ".nhcontrol.json"
#: The journal of a commit under way, or killed: what the next run completes.
JOURNAL = ".nhcontrol-commit.json"
#: Private folders: inside DIR; a first run's, beside DIR's first missing part.
_TMP, _NEW = ".nhcontrol-tmp-", ".nhcontrol-new-"
_NAME_MAX = 255
#: Open a file that may be anyone's: no link followed, no wait on a FIFO.
_WARY = os.O_RDONLY | getattr(os, "O_NOFOLLOW", 0) | getattr(os, "O_NONBLOCK", 0)
_SHA256 = re.compile(r"[0-9a-f]{64}")
_TMP_NAME = re.compile(re.escape(_TMP) + r"[0-9a-f]{8}")
#: Folders beside DIR: a first run's (new); what older versions, which swapped
#: whole folders, left (tmp, old).
_BESIDE = re.compile(r"\.nhcontrol-(new|tmp|old)-[0-9a-f]{8}")


def _fault_point(name: str) -> None:
    """Test hook: ``NHCONTROL_FAULT=SIGNAL@NAME#K`` sends SIGNAL to this process
    the K-th time the run passes NAME (the fault tests kill writers here)."""
    spec = os.environ.get("NHCONTROL_FAULT")
    if not spec:
        return
    sig, _, rest = spec.partition("@")
    where, _, count = rest.partition("#")
    if not re.fullmatch(where, name):
        return
    _FAULT_COUNTS[where] = _FAULT_COUNTS.get(where, 0) + 1
    if _FAULT_COUNTS[where] == int(count or 1):
        os.kill(os.getpid(), getattr(signal, sig))
        time.sleep(1.0)  # a SIGINT arrives as KeyboardInterrupt during this wait


_FAULT_COUNTS: dict = {}


# ---------------------------------------------------------------- single files

def _new_file(path: Path) -> Path:
    """Create an empty, hidden, uniquely named file beside ``path``.

    ``os.open`` with mode 0666 lets the kernel apply the umask: the result
    gets the user's usual permissions without reading the process umask
    (``os.umask`` sets it, a race with other threads).
    """
    while True:
        tmp = path.with_name(f".{path.name}.{secrets.token_hex(6)}{path.suffix}")
        try:
            os.close(os.open(tmp, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o666))
            return tmp
        except FileExistsError:
            continue


@contextmanager
def atomic_path(path: str | os.PathLike):
    """Yield a temporary path beside ``path``; rename it over ``path`` on success.

    An exception or an interrupt leaves any earlier file at ``path``
    untouched and removes the temporary file; a SIGKILL can leave it (a
    hidden ``.NAME.XXXXXXXXXXXX.ext``; inside a :func:`result_set` it goes
    with the set's temporary folder).
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = None
    try:
        tmp = _new_file(path)
        _fault_point("atomic:created")
        yield tmp
        _fault_point("atomic:replace")
        os.replace(tmp, path)
        tmp = None
    finally:
        if tmp is not None:
            with suppress(FileNotFoundError):
                os.unlink(tmp)


def _clean(obj):
    """JSON-safe: NumPy scalars to Python, NaN/inf to None (strict JSON)."""
    if isinstance(obj, dict):
        return {str(k): _clean(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple, np.ndarray)):
        return [_clean(v) for v in obj]
    if isinstance(obj, (np.floating, float)):
        return float(obj) if math.isfinite(obj) else None
    if isinstance(obj, np.integer):
        return int(obj)
    if isinstance(obj, np.bool_):
        return bool(obj)
    if isinstance(obj, Path):
        return str(obj)
    return obj


def write_text(text: str, path) -> Path:
    """Write a text file (markdown tables, notes) atomically."""
    with atomic_path(path) as tmp:
        tmp.write_text(text)
    return Path(path)


def write_json(obj, path) -> Path:
    """Write ``obj`` as indented, strict JSON (non-finite numbers become null)."""
    with atomic_path(path) as tmp:
        tmp.write_text(json.dumps(_clean(obj), indent=2, allow_nan=False) + "\n")
    return Path(path)


def write_csv(path, columns: dict[str, np.ndarray], fmt: str = "%.10g") -> Path:
    """Write equal-length columns as CSV with a header row."""
    names = list(columns)
    data = np.column_stack([np.asarray(columns[n], float) for n in names])
    with atomic_path(path) as tmp:
        np.savetxt(tmp, data, delimiter=",", header=",".join(names), comments="", fmt=fmt)
    return Path(path)


def write_response_csv(resp, path) -> Path:
    """A ``TimeResponseData`` as CSV: ``t`` then every named output."""
    cols = {"t": resp.time}
    cols.update({name: resp.outputs[i] for i, name in enumerate(resp.output_labels)})
    return write_csv(path, cols)


def save_figure(fig, path, dpi: int = 120) -> Path:
    """Save a matplotlib figure as PNG atomically, then close it."""
    import matplotlib.pyplot as plt
    try:
        with atomic_path(path) as tmp:
            fig.savefig(tmp, dpi=dpi, format="png", bbox_inches="tight")
    finally:
        plt.close(fig)
    return Path(path)


# ------------------------------------------------------------ the output folder

def _checked(path) -> tuple[Path, Path]:
    """``path`` resolved and its nearest existing folder; raises, changes nothing."""
    text = os.fsdecode(os.fspath(path))
    if not text.strip():
        raise ValueError("the output directory is an empty path")
    where = f"output directory {text!r}"
    try:
        text.encode("utf-8")
    except UnicodeEncodeError:
        raise ValueError(f"{where}: the name is not valid UTF-8") from None
    expanded = os.path.expanduser(text)
    long = [p for p in Path(expanded).parts if len(os.fsencode(p)) > _NAME_MAX]
    if long:
        raise ValueError(f"{where}: a name in it is longer than {_NAME_MAX} bytes "
                         f"({len(os.fsencode(long[0]))})")
    try:
        mode = os.stat(expanded).st_mode
    except FileNotFoundError:
        mode = None
    except OSError as exc:
        why = {errno.ELOOP: " is a loop of symbolic links",
               errno.ENOTDIR: " has a file, not a folder, among its parents"}
        raise ValueError(where + why.get(exc.errno, f": {exc.strerror}")) from None
    if mode is not None and not stat.S_ISDIR(mode):
        raise ValueError(f"{where} exists and is not a directory")
    out = Path(os.path.realpath(expanded))
    cwd = Path(os.getcwd())
    if out == cwd or out in cwd.parents or out.parent == out:
        raise ValueError(f"{where} is the current directory or contains it: "
                         "choose a sub-folder")
    ancestor = out
    while not os.path.lexists(ancestor):
        ancestor = ancestor.parent
    if not ancestor.is_dir() or not os.access(ancestor, os.W_OK | os.X_OK):
        raise ValueError(f"{where}: {str(ancestor)!r} is not a writable directory")
    return out, ancestor


def check_out_dir(path) -> Path:
    """Check that ``path`` can take a result set; return it resolved. Creates nothing.

    It first completes what killed runs into ``path`` left: a commit under
    way is rolled forward, dead runs' private folders are removed (see
    :mod:`nhcontrol.io`).

    Raises
    ------
    ValueError
        If ``path`` is empty, not valid UTF-8, has a name longer than 255
        bytes, is a loop of symbolic links, an existing non-directory (a
        file, ``/dev/null``), below a file, the current directory or one
        containing it, or if it (or, if it does not exist, its nearest
        existing parent) is not writable; if what a killed run left cannot
        be completed.
    """
    out, ancestor = _checked(path)
    try:
        _clean_beside(out, ancestor)
        if out.is_dir():
            with _dir_lock(out):
                _complete(out)
    except OSError as exc:
        raise ValueError(f"output directory {str(path)!r}: cannot complete what an earlier "
                         f"run left: {exc.strerror}") from None
    return out


def read_manifest(out) -> dict:
    """The manifest of the result set in ``out`` (an empty dict if there is none).

    Its ``files`` are what it claims; :mod:`nhcontrol.io` trusts an entry only
    for a file whose SHA-256 it matches.
    """
    data = _read_json(Path(out) / MANIFEST)
    return data if isinstance(data, dict) and isinstance(data.get("files"), dict) else {}


def proven(out, names) -> list[str]:
    """Those of ``names`` that the manifest of ``out`` proves: files nhcontrol wrote there,
    unchanged since (what a later run may read back as its own)."""
    out = Path(out)
    entries = _entries(read_manifest(out))
    try:
        dev = os.stat(out).st_dev
    except OSError:
        return []
    return [n for n in names if _plain(n) and _verified(out / n, entries.get(n), dev)]


def _read_json(path: Path, limit: int = 1 << 24):
    """The JSON in the regular file ``path`` (None if absent, unreadable, not JSON, a link,
    a FIFO or over ``limit`` bytes)."""
    try:
        fd = os.open(path, _WARY)
    except OSError:
        return None
    with os.fdopen(fd, "rb") as f:
        st = os.fstat(fd)
        if not stat.S_ISREG(st.st_mode) or st.st_size > limit:
            return None
        try:
            return json.loads(f.read())
        except (OSError, ValueError):
            return None


def _plain(name) -> bool:
    """A plain, visible file name (what a manifest or journal may name)."""
    return (isinstance(name, str) and bool(name) and not name.startswith(".")
            and os.path.basename(name) == name and "\0" not in name
            and (os.altsep is None or os.altsep not in name)
            and len(os.fsencode(name)) <= _NAME_MAX)


def _result_name(name: str) -> str:
    if not _plain(name):
        raise ValueError(f"a result file is a plain, visible file name, got {name!r}")
    return name


def _entry_ok(entry) -> bool:
    return (isinstance(entry, dict) and isinstance(entry.get("sha256"), str)
            and bool(_SHA256.fullmatch(entry["sha256"])) and type(entry.get("bytes")) is int)


def _entries(manifest: dict) -> dict:
    """The manifest's well-formed file entries, name -> {bytes, sha256}; others are ignored."""
    files = manifest.get("files") if isinstance(manifest, dict) else None
    return {n: {"bytes": e["bytes"], "sha256": e["sha256"]}
            for n, e in (files.items() if isinstance(files, dict) else ()) if _plain(n)
            and _entry_ok(e)}


# ---------------------------------------------------------- what is nhcontrol's

def _mount_points() -> set[str]:
    """The mount points this process sees (Linux; empty where unknown)."""
    try:
        with open("/proc/self/mountinfo", "rb") as f:
            fields = [line.split(b" ")[4] for line in f]
    except (OSError, IndexError):
        return set()
    octal = re.compile(rb"\\([0-7]{3})")
    return {os.fsdecode(octal.sub(lambda m: bytes([int(m[1], 8)]), p)) for p in fields}


def _is_mount(path) -> bool:
    return os.path.ismount(path) or os.fspath(path) in _mount_points()


def _digest(fd: int) -> str:
    digest = hashlib.sha256()
    for block in iter(lambda: os.read(fd, 1 << 20), b""):
        digest.update(block)
    return digest.hexdigest()


def _entry(path: Path) -> dict:
    """The manifest entry of a file nhcontrol has just written."""
    fd = os.open(path, os.O_RDONLY)
    try:
        return {"bytes": os.fstat(fd).st_size, "sha256": _digest(fd)}
    finally:
        os.close(fd)


def _verified(path: Path, entry, dev: int) -> bool:
    """Whether ``path`` is the file ``entry`` describes, unchanged: a regular file on
    device ``dev``, not a mount point, of that size and SHA-256."""
    if entry is None:
        return False
    try:
        fd = os.open(path, _WARY)
    except OSError:
        return False
    try:
        st = os.fstat(fd)
        return (stat.S_ISREG(st.st_mode) and st.st_dev == dev and st.st_size == entry["bytes"]
                and not _is_mount(path) and _digest(fd) == entry["sha256"])
    finally:
        os.close(fd)


def _obstacle(path: Path, entry, dev: int, content: bool = True) -> str | None:
    """Why ``path`` cannot be replaced (None: absent, or ``entry``'s file unchanged;
    without ``content``, any regular file of ``dev``)."""
    try:
        st = os.lstat(path)
    except FileNotFoundError:
        return None
    if stat.S_ISLNK(st.st_mode):
        return "is a symbolic link"
    if stat.S_ISDIR(st.st_mode):
        return "is a directory"
    if not stat.S_ISREG(st.st_mode):
        return "is not a regular file"
    if st.st_dev != dev or _is_mount(path):
        return "is a mount point"
    if content and not _verified(path, entry, dev):
        return "was not written by nhcontrol or was changed since"
    return None


def _regular(path: Path) -> bool:
    try:
        return stat.S_ISREG(os.lstat(path).st_mode)
    except FileNotFoundError:
        return False


# ------------------------------------------------------------------ locks

def _lock(fd: int, block: bool = False) -> bool | None:
    """Take an exclusive lock on an open folder: True, False if another holds it,
    None where the system has no such locks.

    The lock ends with the process however it ends (SIGKILL too), so the next
    run tells a dead run's private folder from a running one's.
    """
    try:
        import fcntl
    except ImportError:
        return None
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | (0 if block else fcntl.LOCK_NB))
        return True
    except BlockingIOError:
        return False
    except OSError:
        return None


def _open_folder(folder: Path) -> int | None:
    """An open descriptor on a folder, for its lock (None on Windows)."""
    if os.name == "nt":
        return None
    return os.open(folder, os.O_RDONLY | getattr(os, "O_DIRECTORY", 0)
                   | getattr(os, "O_NOFOLLOW", 0))


@contextmanager
def _dir_lock(out: Path, timeout: float = 60.0):
    """Hold the lock of ``out`` that serializes commits into it and their completion."""
    fd = _open_folder(out)
    try:
        deadline = time.monotonic() + timeout
        while fd is not None and _lock(fd) is False:
            if time.monotonic() > deadline:
                raise ValueError(f"output directory {str(out)!r}: another nhcontrol run has "
                                 f"held its lock for over {timeout:.0f} s")
            time.sleep(0.01)
        yield
    finally:
        if fd is not None:
            os.close(fd)


@contextmanager
def _claimed(folder: Path):
    """Yield whether ``folder`` is a dead run's private folder; if so, hold its lock."""
    try:
        fd = _open_folder(folder)
    except OSError:  # gone meanwhile, or not a folder
        yield False
        return
    try:
        held = _lock(fd) if fd is not None else None
        yield held if held is not None else time.time() - os.lstat(folder).st_mtime > 3600
    finally:
        if fd is not None:
            os.close(fd)


def _make_temp(parent: Path, prefix: str) -> tuple[Path, int | None]:
    """Create and lock a private folder ``parent/prefixXXXXXXXX``; its path and lock."""
    while True:
        path = parent / f"{prefix}{secrets.token_hex(4)}"
        try:
            os.mkdir(path, 0o777)  # the umask applies, as for any folder the user makes
        except FileExistsError:
            continue
        try:
            fd = _open_folder(path)
        except FileNotFoundError:  # another run's cleaning took it before it was locked
            continue
        if fd is None:
            return path, None
        _lock(fd, block=True)
        with suppress(FileNotFoundError):
            if os.path.samestat(os.fstat(fd), os.lstat(path)):
                return path, fd
        os.close(fd)


def _rename_noreplace(src: Path, dst: Path) -> bool:
    """Rename ``src`` to ``dst`` unless ``dst`` exists (atomically on Linux); False if it does."""
    if sys.platform == "linux":
        try:
            renameat2 = ctypes.CDLL(None, use_errno=True).renameat2
        except (OSError, AttributeError):
            renameat2 = None
        if renameat2 is not None:
            renameat2.argtypes = [ctypes.c_int, ctypes.c_char_p, ctypes.c_int, ctypes.c_char_p,
                                  ctypes.c_uint]
            at_fdcwd, rename_noreplace = -100, 1
            if renameat2(at_fdcwd, os.fsencode(src), at_fdcwd, os.fsencode(dst),
                         rename_noreplace) == 0:
                return True
            err = ctypes.get_errno()
            if err == errno.EEXIST:
                return False
            if err not in (errno.EINVAL, errno.ENOSYS, errno.ENOTSUP, errno.EOPNOTSUPP):
                raise OSError(err, os.strerror(err), str(dst))
    if os.path.lexists(dst):
        return False
    try:
        os.rename(src, dst)
    except OSError as exc:
        if exc.errno in (errno.EEXIST, errno.ENOTEMPTY):
            return False
        raise
    return True


# -------------------------------------------------- completing and cleaning up

def _remove_temp(folder: Path) -> None:
    """Remove a private folder: the regular files in it, then the folder; anything
    else stays, and a warning names it."""
    dev = os.lstat(folder).st_dev
    left = []
    for e in os.scandir(folder):
        st = e.stat(follow_symlinks=False)
        if stat.S_ISREG(st.st_mode) and st.st_dev == dev:
            with suppress(FileNotFoundError):
                os.unlink(e.path)
        else:
            left.append(e.name)
    if left:
        warnings.warn(f"left {str(folder)!r}: it holds {left[0]!r}, which nhcontrol did not "
                      "put there", stacklevel=3)
    else:
        os.rmdir(folder)


def _read_journal(out: Path) -> dict | None:
    """The journal in ``out`` (None if there is none); raises for one nhcontrol did not write."""
    path = out / JOURNAL
    if not os.path.lexists(path):
        return None
    j = _read_json(path)
    ok = (isinstance(j, dict) and isinstance(j.get("tmp"), str)
          and bool(_TMP_NAME.fullmatch(j["tmp"])) and isinstance(j.get("replace"), dict)
          and isinstance(j.get("delete"), dict)
          and all(map(_plain, [*j["replace"], *j["delete"]]))
          and all(e is None or _entry_ok(e) for e in j["replace"].values())
          and all(map(_entry_ok, j["delete"].values())))
    if not ok:
        raise ValueError(f"output directory {str(out)!r}: {JOURNAL!r} is not the journal of "
                         "an nhcontrol commit; look at it, then move it away")
    return j


def _roll_forward(out: Path, journal: dict) -> list[str]:
    """Complete the commit ``journal`` describes; idempotent (the lock of ``out`` is held).

    Each file still in the private folder is renamed into ``out`` if its target
    is absent or still the previous set's; else the target stays, the new file
    is dropped. The previous set's files listed for removal go if they are
    still the previous set's. The manifest, without the files that did not get
    in, is renamed in last; then the private folder and the journal are removed.

    Returns
    -------
    list of str
        The files of the set (empty if an earlier attempt had renamed the manifest).
    """
    tmp, names = out / journal["tmp"], []
    staged = tmp / MANIFEST
    if _regular(staged):
        dev = os.stat(out).st_dev
        manifest = json.loads(staged.read_text())
        files = _entries(manifest)
        count = len(files)
        for name, old in journal["replace"].items():
            src, dst = tmp / name, out / name
            if _regular(src):
                if not os.path.lexists(dst) or _verified(dst, old, dev):
                    os.replace(src, dst)
                    _fault_point("commit:replaced")
                    continue
                os.unlink(src)  # the target became someone else's: it stays
                files.pop(name, None)
                warnings.warn(f"kept {str(dst)!r}: it changed during the commit; the new set "
                              "goes without it", stacklevel=2)
            elif not _verified(dst, files.get(name), dev):  # not renamed in by an earlier attempt
                files.pop(name, None)
        for name, old in journal["delete"].items():
            if _verified(out / name, old, dev):
                os.unlink(out / name)
                _fault_point("commit:deleted")
        for name in [n for n in files if n not in journal["replace"]]:  # kept ones
            if not _verified(out / name, files[name], dev):
                del files[name]
        if len(files) != count:
            write_json({**manifest, "files": files}, staged)
        os.replace(staged, out / MANIFEST)
        _fault_point("commit:manifest")
        names = list(files)
    if os.path.isdir(tmp) and not os.path.islink(tmp):
        _remove_temp(tmp)
    _fault_point("commit:cleaned")
    with suppress(FileNotFoundError):
        os.unlink(out / JOURNAL)
    return names


def _complete(out: Path) -> None:
    """With the lock of ``out`` held: roll a dead run's commit forward, then remove
    dead runs' private folders."""
    journal = _read_journal(out)
    if journal is not None:
        _roll_forward(out, journal)
    for e in os.scandir(out):
        if _TMP_NAME.fullmatch(e.name) and e.is_dir(follow_symlinks=False):
            with _claimed(Path(e.path)) as dead:
                if dead:
                    _remove_temp(Path(e.path))


def _stem(name: str) -> str:
    """``name`` as private folders beside it carry it: short enough for their suffix."""
    raw = os.fsencode(name)
    return name if len(raw) <= 200 else hashlib.sha256(raw).hexdigest()[:16]


def _beside(out: Path, ancestor: Path) -> tuple[Path, str]:
    """Where a first run into ``out`` makes its private folder, and its name's start."""
    if ancestor in (out, out.parent):
        return out.parent, f".{_stem(out.name)}"
    return ancestor, f".{_stem(out.relative_to(ancestor).parts[0])}"


def _clean_beside(out: Path, ancestor: Path) -> None:
    """Remove dead first runs' private folders for ``out``, and what older versions
    left beside it (see :func:`_clean_legacy`)."""
    parent, start = _beside(out, ancestor)
    for sib in sorted(parent.glob(f"{glob.escape(start)}.nhcontrol-*")):  # -old- before -tmp-
        kind = _BESIDE.fullmatch(sib.name[len(start):])
        if not (kind and os.path.isdir(sib) and not os.path.islink(sib)):
            continue
        with _claimed(sib) as dead:
            if dead and kind[1] == "new":
                _remove_temp(sib)
            elif dead and parent == out.parent:
                _clean_legacy(sib, out, taken_out=kind[1] == "old")


def _clean_legacy(sib: Path, out: Path, taken_out: bool) -> None:
    """An older version's leftover beside ``out``: put back, or thinned.

    Those versions swapped whole folders, so ``sib`` can be the previous set
    with the user's originals (and file systems mounted in it), of which
    ``out`` has links or copies. What is provably a link or an equal copy of
    the entry at the same place in ``out``, or a file its own manifest proves,
    is removed; the rest stays, with a warning.
    """
    if taken_out and not os.path.lexists(out):
        os.rename(sib, out)  # killed between the two renames of its swap: the set back
        return
    proven = _entries(read_manifest(sib))
    if _thin(sib, out, proven, os.lstat(sib).st_dev, _mount_points()):
        with suppress(FileNotFoundError):
            os.unlink(sib / MANIFEST)
        os.rmdir(sib)
    else:
        warnings.warn(f"left {str(sib)!r}, an older nhcontrol's leftover: it holds files that "
                      f"are not copies of those in {str(out)!r}; look through it, then remove "
                      "it", stacklevel=3)


def _thin(folder: Path, twin: Path, proven: dict, dev: int, mounts: set) -> bool:
    """Remove from ``folder`` what ``twin`` holds too, or ``proven`` proves; whether all went
    (a top-level manifest aside). Never crosses into another file system."""
    empty = True
    for e in os.scandir(folder):
        st = e.stat(follow_symlinks=False)
        if proven is not None and e.name == MANIFEST and stat.S_ISREG(st.st_mode):
            continue
        if st.st_dev != dev or e.path in mounts:
            empty = False
        elif stat.S_ISDIR(st.st_mode):
            if _thin(Path(e.path), twin / e.name, None, dev, mounts):
                os.rmdir(e.path)
            else:
                empty = False
        elif _copy_of(Path(e.path), st, twin / e.name) or _verified(
                Path(e.path), (proven or {}).get(e.name), dev):
            os.unlink(e.path)
        else:
            empty = False
    return empty


def _copy_of(path: Path, st: os.stat_result, twin: Path) -> bool:
    """Whether ``twin`` is the same file (a hard link), or an equal link or regular file."""
    try:
        tst = os.lstat(twin)
    except OSError:
        return False
    if os.path.samestat(st, tst):
        return True
    if stat.S_ISLNK(st.st_mode):
        return stat.S_ISLNK(tst.st_mode) and os.readlink(path) == os.readlink(twin)
    return (stat.S_ISREG(st.st_mode) and stat.S_ISREG(tst.st_mode)
            and st.st_size == tst.st_size and _entry(path) == _entry(twin))


# ----------------------------------------------------------------- result sets

class ResultSet:
    """The result set being written; see :func:`result_set`.

    Attributes
    ----------
    out : Path
        The output directory (resolved).
    dir : Path
        The private folder the files are written into until the commit.
    previous : dict
        The manifest of the set ``out`` held before (empty if none).
    meta : dict
        Extra entries for the manifest (JSON-able).
    paths : list of Path
        After the commit: the final paths of the set's files, in the order
        :meth:`file` named them.
    """

    def __init__(self, out, command: str | None = None, keep=(), names=None):
        self.out, ancestor = _checked(out)
        self.command = command
        self.keep = set(keep)
        self.meta: dict = {}
        self.paths: list[Path] = []
        self.previous: dict = {}
        self._declared = [_result_name(n) for n in names or ()]
        self._names: list[str] = []
        self._journaled = False
        try:
            _clean_beside(self.out, ancestor)
            if self.out.is_dir():
                with _dir_lock(self.out):
                    _complete(self.out)
                    self.previous = read_manifest(self.out)
                    self._refuse([MANIFEST, *self._declared])
                    self.dir, self._fd = _make_temp(self.out, _TMP)
            else:
                parent, start = _beside(self.out, ancestor)
                self.dir, self._fd = _make_temp(parent, start + _NEW)
        except OSError as exc:
            raise ValueError(f"cannot write into output directory {str(out)!r}: "
                             f"{exc.strerror}") from None

    def _refuse(self, names) -> None:
        """Raise if a file of ``names`` in ``out`` is not absent or the previous set's."""
        if not self.out.is_dir():
            return  # a first run: nothing there yet (the commit checks again)
        entries, dev = _entries(read_manifest(self.out)), os.stat(self.out).st_dev
        for name in names:
            why = _obstacle(self.out / name, entries.get(name), dev, content=name != MANIFEST)
            if why:
                raise ValueError(f"output directory {str(self.out)!r}: {name!r} {why}; move it "
                                 "away or choose another --out")

    def file(self, name: str) -> Path:
        """The path to write result file ``name`` to (a plain name, no folders).

        A name not declared to :func:`result_set` is checked now.
        """
        if name not in self._names:
            if name not in self._declared:
                self._refuse([_result_name(name)])
            self._names.append(name)
        return self.dir / name

    def names(self) -> list[str]:
        """The files of the set: those named by :meth:`file`, then any others written."""
        present = {e.name for e in os.scandir(self.dir)
                   if not e.name.startswith(".") and e.is_file(follow_symlinks=False)}
        return [n for n in self._names if n in present] + sorted(present - set(self._names))

    def _manifest(self, files: dict) -> dict:
        return {"nhcontrol": _version(), "command": self.command,
                "created": time.strftime("%Y-%m-%dT%H:%M:%S%z"), **self.meta, "files": files}

    def commit(self) -> list[Path]:
        """Move the files into ``out`` (see :mod:`nhcontrol.io`); return their final paths."""
        names = self.names()
        _fault_point("commit:files")
        if self.dir.parent != self.out and self._place_whole(names):
            return self.paths
        with _dir_lock(self.out):
            _complete(self.out)
            journal = self._journal(names)
            try:
                _fault_point("commit:journal")
                names = _roll_forward(self.out, journal)
            except BaseException:
                with suppress(BaseException):  # from where it stopped; else the next run does
                    _roll_forward(self.out, journal)
                raise
        self.paths = [self.out / n for n in names]
        return self.paths

    def _place_whole(self, names) -> bool:
        """A first run: rename the private folder to ``out``, making its parents now.

        False if ``out`` appeared meanwhile: the folder then moves into it and
        the commit goes on as into any existing ``out``.
        """
        write_json(self._manifest({n: _entry(self.dir / n) for n in names}), self.dir / MANIFEST)
        os.makedirs(self.out.parent, exist_ok=True)
        if _rename_noreplace(self.dir, self.out):
            self.close()  # its lock sits on out now
            self.paths = [self.out / n for n in names]
            return True
        os.unlink(self.dir / MANIFEST)
        inner = self.out / f"{_TMP}{secrets.token_hex(4)}"
        try:
            os.rename(self.dir, inner)  # the lock moves with the folder
        except OSError as exc:
            if exc.errno != errno.EXDEV:
                raise
            inner, fd = _make_temp(self.out, _TMP)
            for n in names:
                shutil.copy2(self.dir / n, inner / n)
            _remove_temp(self.dir)
            self.close()
            self._fd = fd
        self.dir = inner
        return False

    def _journal(self, names) -> dict:
        """Check the targets again, stage the manifest, write the journal (lock held)."""
        self.previous = read_manifest(self.out)
        self._refuse([MANIFEST, *names])
        entries, dev = _entries(self.previous), os.stat(self.out).st_dev
        files = {n: _entry(self.dir / n) for n in names}
        kept = {n: entries[n] for n in sorted(self.keep) if n in entries and n not in files
                and _verified(self.out / n, entries[n], dev)}
        write_json(self._manifest({**files, **kept}), self.dir / MANIFEST)
        journal = {"tmp": self.dir.name,
                   "replace": {n: entries.get(n) if os.path.lexists(self.out / n) else None
                               for n in names},
                   "delete": {n: e for n, e in entries.items()
                              if n not in files and n not in self.keep}}
        write_json(journal, self.dir / JOURNAL)
        os.replace(self.dir / JOURNAL, self.out / JOURNAL)  # whole or absent
        self._journaled = True
        return journal

    def discard(self) -> None:
        """Remove the private folder, unless the commit has begun (it then completes)."""
        if not self._journaled:
            with suppress(OSError):
                _remove_temp(self.dir)

    def close(self) -> None:
        if self._fd is not None:
            os.close(self._fd)
            self._fd = None


def _version() -> str:
    from . import __version__
    return __version__


@contextmanager
def result_set(out, command: str | None = None, keep=(), names=None):
    """Write a command's files into ``out`` as one set, replacing only what nhcontrol wrote.

    Parameters
    ----------
    out : path
        The output directory; checked at once (:func:`check_out_dir`), so
        open the set before a long computation.
    command : str, optional
        Recorded in the manifest.
    keep : iterable of str
        Files of the previous set to keep when this run does not write them
        (``reproduce --only`` keeps the other groups' figures).
    names : iterable of str, optional
        The files the run will write, checked now, before the work: each must
        be absent from ``out`` or the previous set's, unchanged. A file named
        later by :meth:`ResultSet.file` is checked then.

    Yields
    ------
    ResultSet
        Write each file to ``rs.file(name)``; ``rs.paths`` holds the final
        paths once the block has ended.

    Raises
    ------
    ValueError
        If ``out`` cannot take a result set (:func:`check_out_dir`), or a
        file of ``names`` is there and not the previous set's unchanged (a
        user's file or folder, an edited result, a link); the message names it.
    """
    rs = ResultSet(out, command, keep, names)
    try:
        _fault_point("set:open")
        yield rs
        rs.commit()
    except BaseException:
        rs.discard()
        raise
    finally:
        rs.close()

"""Output folders that hold one run each: checked, locked, emptied of the previous run, marked when done.

A command that writes into ``--out`` (``run``, ``table1``, ``analyse``, ``report``) holds the folder
with a :class:`RunFolder` while it works:

1. the path is checked (:func:`check_out`): not empty, not a file, not under a file, writable;
   a problem is one :class:`OutDirError` naming the path;
2. it takes a lock: the file ``.rcm-cosim.lock`` in the folder, locked with ``flock`` (the kernel
   releases it when the process ends, however it ends, so a killed run leaves no stale lock) and holding
   the pid, command and start time of the run. A second run into the same folder is refused with a
   :class:`FolderBusy` naming them;
3. the previous run's files are **moved aside** into ``previous/`` (the one before that is deleted),
   so a folder never mixes two runs and the last results survive one mistaken re-run. A folder that is
   not empty and was not written by rcm-cosim (no ``complete.json`` nor ``run_error.json``, and
   entries other than :data:`KNOWN_OUTPUTS`) is refused rather than emptied;
4. when the command completes, ``complete.json`` (:data:`MARKER`) is written last and atomically
   (:func:`write_atomic`: a temporary file in the same folder, then ``os.replace``). A folder whose
   ``complete.json`` is missing holds partial results; then ``run_error.json`` says why (the master's
   record of a failed or interrupted co-simulation, or :func:`write_error_record`'s for a failure
   outside it).
"""

from __future__ import annotations

import contextlib
import fnmatch
import json
import os
import shutil
import socket
import sys
import tempfile
import time
import traceback
from pathlib import Path

from rcm_cosim import __version__
from rcm_cosim.errors import RcmCosimError

try:
    import fcntl
except ImportError:  # pragma: no cover - not POSIX: the lock falls back to an exclusive create
    fcntl = None

__all__ = ["OutDirError", "FolderBusy", "RunFolder", "check_out", "write_atomic", "write_error_record",
           "is_complete", "LOCK_NAME", "MARKER", "PREVIOUS", "ERROR_RECORD", "KNOWN_OUTPUTS"]

LOCK_NAME = ".rcm-cosim.lock"
MARKER = "complete.json"
PREVIOUS = "previous"
ERROR_RECORD = "run_error.json"

#: Names (shell patterns) the commands write into an output folder; a non-empty folder without a
#: marker or error record is emptied only if every entry matches one of them.
KNOWN_OUTPUTS = (MARKER, ERROR_RECORD, "run_error.txt", "signals.csv", "summary.json", "replay.html", "*.png",
                 "table1.md", "table1.html", "table1.json", "cases", "no-servo-feedforward", "equal-gain", "pivot",
                 "analysis.json", "analysis.md", "index.md", "index.html", "parameters.md", "parameters.html",
                 "table1", "stability", "stability.md", "stability.html", "xy", "xz",
                 "runs", "runs.csv", "runs.parquet", "sweep.json", "sweep.md", "sweep.html", "robustness",
                 ".rcm-cosim.stop", ".dask-scratch")


class OutDirError(RcmCosimError):
    """An output folder that cannot be used (empty path, a file, under a file, not writable, foreign)."""


class FolderBusy(OutDirError):
    """The output folder is held by another run (the message names its pid, command and start time)."""


def check_out(path, option: str = "--out") -> Path:
    """The output folder ``path`` as a Path, or an OutDirError saying in one line why it cannot be used.

    The folder need not exist; its nearest existing ancestor must be a writable folder.
    """
    if path is None or str(path).strip() == "":
        raise OutDirError(f"{option}: empty path; give an output folder (e.g. {option} out/run)")
    p = Path(path)
    if p.exists() and not p.is_dir():
        raise OutDirError(f"{option} {p}: is a file, not a folder")
    existing = p
    while not existing.exists():
        if existing.parent == existing:
            break
        existing = existing.parent
    if not existing.is_dir():
        raise OutDirError(f"{option} {p}: {existing} is a file, so no folder can be made under it")
    if not os.access(existing, os.W_OK | os.X_OK):
        raise OutDirError(f"{option} {p}: {existing} is not writable (permission denied)")
    return p


def write_atomic(path, text: str) -> Path:
    """Write ``text`` to ``path`` so that a reader sees the old file or the whole new one, never a part.

    The text goes to a temporary file in the same folder (same file system), is flushed to disk and
    renamed over ``path`` with ``os.replace``; on any failure the temporary file is removed.
    """
    path = Path(path)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as f:
            f.write(text)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path


def is_complete(folder) -> bool:
    """True if ``folder`` holds a completed run (its :data:`MARKER` exists)."""
    return (Path(folder) / MARKER).is_file()


def write_error_record(folder, exc: BaseException, command: str | None = None) -> Path | None:
    """Write ``run_error.json`` (and ``run_error.txt``) for ``exc`` into ``folder`` unless one is there.

    The co-simulation master writes its own record when a run fails or is interrupted inside the
    loop; this one covers what happens outside it (set-up, figures, a study between its runs).
    Returns the record's path, or None if the folder is gone or not writable.
    """
    folder = Path(folder)
    record = folder / ERROR_RECORD
    if record.exists() or not folder.is_dir():
        return None
    signum = getattr(exc, "signum", None)
    info = {"exception": type(exc).__name__, "message": str(exc) or type(exc).__name__, "command": command,
            "interrupted": isinstance(exc, KeyboardInterrupt), "signal": signum,
            "time": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
            "traceback": "".join(traceback.format_exception(type(exc), exc, exc.__traceback__))}
    try:
        write_atomic(record, json.dumps(info, indent=2, default=str) + "\n")
        (folder / "run_error.txt").write_text(f"{info['message']}\n\n{info['traceback']}", encoding="utf-8")
    except OSError:
        return None
    return record


def _holder(path: Path) -> str:
    """Who holds the lock file ``path``, as text for a message."""
    try:
        info = json.loads(path.read_text(encoding="utf-8"))
        return f"pid {info['pid']} on {info['host']}, `{info['command']}`, started {info['started']}"
    except (OSError, ValueError, KeyError, TypeError):
        return "a run that is just starting"


class RunFolder:
    """Hold an output folder for one run (module docstring): check, lock, set aside, mark.

    Parameters
    ----------
    path : path-like
        The output folder (made if missing).
    command : str
        What runs, for the lock, the marker and the messages (default: this process's command line).
    keep : bool
        Keep the folder's files (a resumed sweep adds to them): no ``previous/``; only the last
        marker and error record go, as the folder is being worked on again.

    Use as a context manager: on a normal exit the marker is written (:meth:`complete`); on an
    exception an error record is written if none is there, the exception gets ``partial_dir`` (this
    folder) unless it has one, and the lock is released either way.
    """

    def __init__(self, path, command: str | None = None, keep: bool = False):
        self.path = check_out(path)
        self.command = command or " ".join([Path(sys.argv[0]).name] + sys.argv[1:])
        self.keep = keep
        self.started = None
        self._fd = None

    def __enter__(self) -> "RunFolder":
        self.open()
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        try:
            if exc is None:
                self.complete()
            else:
                write_error_record(self.path, exc, self.command)
                if getattr(exc, "partial_dir", None) is None:
                    try:
                        exc.partial_dir = self.path
                    except AttributeError:  # pragma: no cover - an exception type without a __dict__
                        pass
        finally:
            self.release()

    def open(self) -> "RunFolder":
        """Make the folder, take the lock and move the previous run's files into ``previous/``."""
        try:
            self.path.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise OutDirError(f"--out {self.path}: cannot make the folder: {exc.strerror or exc}") from None
        self._lock()
        try:
            if self.keep:
                for name in (MARKER, ERROR_RECORD, "run_error.txt"):
                    (self.path / name).unlink(missing_ok=True)
            else:
                self._set_aside()
        except BaseException:
            self.release()
            raise
        return self

    def _lock(self) -> None:
        lock = self.path / LOCK_NAME
        self.started = time.strftime("%Y-%m-%d %H:%M:%S %Z")
        info = json.dumps({"pid": os.getpid(), "host": socket.gethostname(), "command": self.command,
                           "started": self.started})
        while True:
            try:
                fd = os.open(lock, os.O_RDWR | os.O_CREAT | (0 if fcntl else os.O_EXCL), 0o644)
            except FileExistsError:  # pragma: no cover - without flock only
                raise FolderBusy(f"--out {self.path}: in use by another run ({_holder(lock)})") from None
            except OSError as exc:
                raise OutDirError(f"--out {self.path}: cannot write in it: {exc.strerror or exc}") from None
            if fcntl is None:  # pragma: no cover
                break
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except OSError:
                os.close(fd)
                raise FolderBusy(f"--out {self.path}: in use by another run ({_holder(lock)}); wait for it "
                                 "to end or choose another --out") from None
            try:  # the holder before us may have removed the file between our open and our lock
                same = os.stat(lock).st_ino == os.fstat(fd).st_ino
            except FileNotFoundError:
                same = False
            if same:
                break
            os.close(fd)
        os.ftruncate(fd, 0)
        os.write(fd, info.encode())
        self._fd = fd

    def _set_aside(self) -> None:
        entries = [p for p in self.path.iterdir() if p.name not in (LOCK_NAME, PREVIOUS)]
        if not entries:
            return
        ours = any((self.path / n).exists() for n in (MARKER, ERROR_RECORD)) or all(
            any(fnmatch.fnmatch(p.name, pat) for pat in KNOWN_OUTPUTS) for p in entries)
        if not ours:
            names = ", ".join(sorted(p.name for p in entries)[:5])
            raise OutDirError(f"--out {self.path}: not empty and not an rcm-cosim output folder (holds {names}"
                              f"{', ...' if len(entries) > 5 else ''}); give a new or empty folder")
        previous = self.path / PREVIOUS
        if previous.is_dir() and not previous.is_symlink():
            shutil.rmtree(previous)
        else:
            previous.unlink(missing_ok=True)
        previous.mkdir()
        for p in entries:
            os.replace(p, previous / p.name)

    def files(self) -> list[str]:
        """Every file under the folder (relative, sorted), without the lock and ``previous/``."""
        out = []
        for p in sorted(self.path.rglob("*")):
            rel = p.relative_to(self.path)
            if p.is_file() and rel.parts[0] not in (LOCK_NAME, PREVIOUS) and p.name != MARKER:
                out.append(rel.as_posix())
        return out

    def complete(self, **info) -> Path:
        """Write the marker :data:`MARKER` last and atomically: command, start and end time, files."""
        data = {"status": "complete", "command": self.command, "pid": os.getpid(), "started": self.started,
                "finished": time.strftime("%Y-%m-%d %H:%M:%S %Z"), "rcm_cosim": __version__, **info,
                "files": self.files()}
        return write_atomic(self.path / MARKER, json.dumps(data, indent=2) + "\n")

    @contextlib.contextmanager
    def held(self):
        """Hold only the lock, for adding a file to a finished run's folder (``rcm-cosim replay``): the
        run's files stay where they are and its marker is not rewritten; a running command is refused."""
        self._lock()
        try:
            yield self
        finally:
            self.release()

    def release(self) -> None:
        """Remove the lock file and release the lock (safe to call twice)."""
        if self._fd is None:
            return
        try:
            (self.path / LOCK_NAME).unlink(missing_ok=True)
        except OSError:
            pass
        os.close(self._fd)
        self._fd = None

"""Recorded signals of a run: time plus named columns with units, streamed to CSV.

While a run goes on, rows are buffered and appended to ``signals.csv`` in chunks
(each chunk written with one call and flushed), so a crash loses at most the last
chunk.

Memory is bounded when the rows stream to a file: besides the chunk being filled,
the recording keeps at most ``keep_rows`` rows in memory (default: about
:data:`KEEP_BYTES`). Up to that many rows it holds every row, and the accessors
(``rec.time``, ``rec[name]``, ``rec.vector``, ...) work as on a full array. Past
it, it keeps every ``stride``-th row (``stride`` doubles each time the copy is
full, so the kept rows stay evenly spaced) and the accessors raise: a decimated
copy is not silently used where all rows are needed. Then :meth:`Recording.kept`
gives the decimated copy (for figures) and :meth:`Recording.all_rows` reads the
named columns, exactly, from the file in chunks. Quantities over every row (the
metrics of a run) are computed while the run goes on by *observers*: functions
given each chunk of rows before it leaves memory. A recording without a file is
the only copy of the data and keeps every row (its memory grows with the run). The CSV header is ``time [s]`` followed by ``name [unit]`` for
every signal (``name`` alone when the unit is unknown); values are written with
``repr`` (shortest text that reads back to the same float64), so a file loaded
with :meth:`Recording.from_csv` holds exactly the numbers recorded.

Turning floats into exact text costs about 1 us per value in CPython, more than
the rest of a master step for a few dozen signals. For long recordings the text is
therefore produced by a small writer process (``writer="process"``, chosen by
``"auto"`` above :data:`PROCESS_MIN_VALUES` values): the main process sends each
chunk as raw float64 bytes through a pipe and the writer formats, appends and
flushes. The writer ignores Ctrl-C and ends when the pipe closes, so what was sent
reaches the file even if the main process dies. If it falls behind, the pipe fills
and the main process waits (the run is then limited by the formatting speed).
"""

from __future__ import annotations

import csv
import io
import itertools
import os
import re
import subprocess
import sys
from pathlib import Path
from typing import Any, Callable, Iterable, Mapping, Sequence

import numpy as np

from rcm_cosim.cosim.errors import CosimError, close_matches

__all__ = ["Recording", "column_header", "parse_header", "PROCESS_MIN_VALUES", "KEEP_BYTES"]

#: ``writer="auto"`` uses a writer process when rows x columns exceeds this (about 0.2 s of formatting).
PROCESS_MIN_VALUES = 200_000

#: Bytes of a chunk when ``chunk_rows`` is not given.
CHUNK_BYTES = 128 * 1024

#: Bytes of the rows kept in memory by a recording that streams to a file, when ``keep_rows`` is not
#: given (64 MiB: about 110 s of the closed loop's 77 columns at 1 ms, all rows; longer runs decimate).
KEEP_BYTES = 64 * 1024 * 1024

#: Rows of signals.csv parsed at a time by :meth:`Recording.from_csv`.
READ_ROWS = 20_000

# The writer process: stdlib only (fast start); formats rows of float64 as CSV lines.
_WRITER = r"""
import signal, sys
from array import array
signal.signal(signal.SIGINT, signal.SIG_IGN)
path, ncols = sys.argv[1], int(sys.argv[2])
fmt = ",".join(["%r"] * ncols) + "\n"
size = 8 * ncols
src = sys.stdin.buffer
pending = b""
with open(path, "a", encoding="utf-8", newline="") as f:
    while True:
        data = src.read1(1 << 20)
        if not data:
            break
        pending += data
        n = len(pending) // size * size
        if n:
            a = array("d")
            a.frombytes(pending[:n])
            pending = pending[n:]
            v = a.tolist()
            f.write("".join([fmt % tuple(v[i:i + ncols]) for i in range(0, len(v), ncols)]))
            f.flush()
"""

_HEADER = re.compile(r"^(.*\S) \[([^\[\]]*)\]$")


def column_header(name: str, unit: str | None) -> str:
    """CSV header of a column: ``name [unit]``, or ``name`` without a unit."""
    return f"{name} [{unit}]" if unit else name


def parse_header(text: str) -> tuple[str, str | None]:
    """Inverse of :func:`column_header`.

    A trailing `` [...]`` preceded by a space is the unit; array element names such
    as ``arm.q[1]`` have no space before the bracket and are left alone.
    """
    m = _HEADER.match(text)
    if m:
        return m.group(1), (m.group(2) or None)
    return text, None


class Recording:
    """Time and named signals of a run.

    Parameters
    ----------
    names : sequence of str
        Signal names (``instance.variable``), without time.
    units : Mapping[str, str | None] or sequence, optional
        Unit per signal.
    path : path-like, optional
        CSV file to stream to (created/overwritten); None keeps the rows in memory only.
    capacity : int
        Rows expected (chooses the writer; the memory allocated grows as needed, up to ``keep_rows``).
    chunk_rows : int, optional
        Rows buffered before they are written and flushed (default: about
        :data:`CHUNK_BYTES` of data, at least 50 rows).
    writer : {"auto", "process", "inline"}
        Who formats the CSV text: a writer process, this process, or ``"auto"``
        (a process when ``capacity x columns`` exceeds :data:`PROCESS_MIN_VALUES`).
    aliases : Mapping[str, str], optional
        Other names of a signal (e.g. the FMU input a block output drives).
    meta : Mapping, optional
        Free-form run information (not written to the CSV).
    keep_rows : int, optional
        Most rows kept in memory when streaming to ``path`` (default: :data:`KEEP_BYTES` of rows,
        at least 1000); past it the copy in memory is decimated (module docstring). Ignored
        without a path (every row is kept).
    observers : sequence of callables, optional
        ``observer(recording, rows)`` is called with every chunk of rows (``(k, 1 + signals)``,
        time first; a view, valid during the call) once it is written.

    Notes
    -----
    Access a column with ``rec["arm.q[1]"]`` (numpy view), ``rec.time`` and
    ``rec.vector("arm.q")`` for the ``(rows, n)`` array of ``arm.q[1..n]``.
    """

    def __init__(self, names: Sequence[str], units: Mapping[str, str | None] | Sequence | None = None,
                 *, path: str | os.PathLike | None = None, capacity: int = 1024,
                 chunk_rows: int | None = None, writer: str = "auto",
                 aliases: Mapping[str, str] | None = None, meta: Mapping[str, Any] | None = None,
                 keep_rows: int | None = None, observers: Sequence[Callable[["Recording", np.ndarray], None]] = ()):
        names = tuple(names)
        if len(set(names)) != len(names) or "time" in names:
            dup = sorted({n for n in names if names.count(n) > 1 or n == "time"})
            raise CosimError(f"recording: duplicate signal names {', '.join(dup)}")
        self.names = names
        if units is None:
            units = {}
        if not isinstance(units, Mapping):
            units = dict(zip(names, units))
        self.units: dict[str, str | None] = {n: units.get(n) for n in names}
        self._index = {n: i + 1 for i, n in enumerate(names)}
        self.aliases = dict(aliases or {})
        for a, target in self.aliases.items():
            if target not in self._index:
                raise CosimError(f"recording: alias '{a}' points to unknown signal '{target}'")
        self.meta: dict[str, Any] = dict(meta or {})
        ncols = len(names) + 1
        if chunk_rows is None:
            chunk_rows = max(50, CHUNK_BYTES // (8 * ncols))
        self.chunk_rows = max(int(chunk_rows), 1)
        if writer not in ("auto", "process", "inline"):
            raise CosimError(f"recording: writer must be 'auto', 'process' or 'inline', got {writer!r}")
        self.path = None if path is None else Path(path)
        if self.path is None:
            self.keep_rows = None
        else:
            self.keep_rows = max(int(keep_rows), 2) if keep_rows is not None else max(1000, KEEP_BYTES // (8 * ncols))
        self.observers = list(observers)
        self._pending = np.empty((self.chunk_rows, ncols))  # the chunk being filled
        self._np = 0
        start = max(min(int(capacity), self.keep_rows or int(capacity), 1 << 16), 1)
        self._data = np.empty((start, ncols))  # the rows kept: global rows 0, stride, 2 stride, ...
        self._kept = 0
        self._stride = 1
        self._n = 0  # rows appended
        self._last_time: float | None = None
        self._file = None
        self._proc: subprocess.Popen | None = None
        self._fmt = ",".join(["%r"] * ncols) + "\n"
        if self.path is not None:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            with open(self.path, "w", newline="", encoding="utf-8") as f:
                f.write(self._header_line())
            if writer == "process" or (writer == "auto" and int(capacity) * ncols > PROCESS_MIN_VALUES):
                self._proc = _start_writer(self.path, ncols)
            if self._proc is None:
                self._file = open(self.path, "a", newline="", encoding="utf-8")

    # -- writing -----------------------------------------------------------------

    def _header_line(self) -> str:
        buf = io.StringIO()
        csv.writer(buf, lineterminator="\n").writerow(
            ["time [s]"] + [column_header(n, self.units[n]) for n in self.names])
        return buf.getvalue()

    def append(self, t: float, row: np.ndarray | Sequence[float]) -> None:
        """Add one row: time ``t`` [s] and the signal values in :attr:`names` order."""
        i = self._np
        d = self._pending[i]
        d[0] = t
        d[1:] = row
        self._np = i + 1
        self._n += 1
        if self._np == self.chunk_rows:
            self.flush()

    def flush(self) -> None:
        """Send the buffered rows to the file (or the writer process), keep them, give them to the observers."""
        if self._np == 0:
            return
        rows = self._pending[: self._np]
        first = self._n - self._np
        if self._proc is not None:
            data = rows.tobytes()
            # marked sent before the write: a signal's exception inside write() or flush() (blocked on a
            # full pipe) leaves the bytes in the pipe's buffer, which close() delivers; left pending, the
            # rows were written twice (a whole chunk duplicated in signals.csv)
            self._np = 0
            try:
                self._proc.stdin.write(data)
                self._proc.stdin.flush()
            except (BrokenPipeError, OSError) as exc:
                self._writer_failed(exc)
        elif self._file is not None:
            fmt = self._fmt
            text = "".join([fmt % tuple(r) for r in rows.tolist()])
            self._np = 0  # as above: the text is written whole by this one call
            self._file.write(text)
            self._file.flush()
        self._np = 0
        self._last_time = float(rows[-1, 0])
        self._keep(rows, first)
        for observe in self.observers:
            observe(self, rows)

    def _keep(self, rows: np.ndarray, first: int) -> None:
        """Copy into memory the rows of ``rows`` (global rows ``first ..``) on the kept grid; halve the
        kept copy (doubling the stride) while it would exceed ``keep_rows``."""
        while True:
            sel = rows[(-first) % self._stride:: self._stride]
            need = self._kept + len(sel)
            if self.keep_rows is None or need <= self.keep_rows:
                break
            half = (self._kept + 1) // 2
            self._data[:half] = self._data[: self._kept: 2]
            self._kept, self._stride = half, 2 * self._stride
        if need > self._data.shape[0]:
            size = max(need, 2 * self._data.shape[0])
            new = np.empty((size if self.keep_rows is None else min(size, self.keep_rows), rows.shape[1]))
            new[: self._kept] = self._data[: self._kept]
            self._data = new
        self._data[self._kept: need] = sel
        self._kept = need

    def close(self) -> None:
        """Write everything, close the CSV file and wait for the writer process.

        The rows kept stay available in memory.
        """
        if self._proc is not None:
            self.flush()
            proc, self._proc = self._proc, None
            try:
                proc.stdin.close()
            except OSError:
                pass
            code = proc.wait()
            if code != 0:
                self._proc = proc
                self._writer_failed(None)
        if self._file is not None:
            self.flush()
            self._file.close()
            self._file = None
        self.flush()

    def _writer_failed(self, exc: BaseException | None) -> None:
        proc, self._proc = self._proc, None
        err = ""
        if proc is not None:
            try:
                proc.stdin.close()
            except OSError:
                pass
            proc.wait()
            err = proc.stderr.read().decode("utf-8", "replace").strip() if proc.stderr else ""
        raise CosimError(f"recording: the writer process for {self.path} failed"
                         f"{f' ({exc})' if exc else ''}{': ' + err if err else ''}", path=self.path)

    @property
    def writer(self) -> str:
        """``process`` or ``inline`` while streaming to a file, else ``none``."""
        return "process" if self._proc is not None else "inline" if self._file is not None else "none"

    def __enter__(self) -> "Recording":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def to_csv(self, path: str | os.PathLike) -> Path:
        """Write all rows to ``path`` (independent of the streamed file; needs every row in memory)."""
        data = self.data
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        with open(path, "w", newline="", encoding="utf-8") as f:
            f.write(self._header_line())
            fmt = self._fmt
            f.write("".join([fmt % tuple(r) for r in data.tolist()]))
        return path

    # -- reading -------------------------------------------------------------------

    @classmethod
    def from_csv(cls, path: str | os.PathLike, columns: Sequence[str] | None = None) -> "Recording":
        """Load a CSV written by a Recording (a trailing partial line is ignored).

        The file is parsed :data:`READ_ROWS` lines at a time; ``columns`` (signal names, time is
        always read) limits what is kept in memory to those columns (only they are parsed).

        Raises
        ------
        CosimError
            If the file is missing or not text, has no ``time [s]`` first column, lacks a column
            asked for, or a row has the wrong number of values or a non-number (the message names
            file and line).
        """
        path = Path(path)
        try:
            with open(path, encoding="utf-8", newline="") as f:
                header, names, units, use = _read_header(f, path, columns)
                rec = cls([names[i - 1] for i in use[1:]], {names[i - 1]: units[i - 1] for i in use[1:]})
                lineno = 2
                while True:
                    lines = list(itertools.islice(f, READ_ROWS))
                    if not lines:
                        break
                    if not lines[-1].endswith("\n"):
                        lines = lines[:-1]  # a crash may leave a partial last line (only at the end)
                    rows = _parse_rows(lines, lineno, len(header), use, path)
                    rec._keep(rows, rec._n)
                    rec._n += len(rows)
                    lineno += len(lines)
        except (OSError, UnicodeDecodeError) as exc:
            raise CosimError(f"cannot read recording {path}: {exc}", path=path) from exc
        if rec._n:
            rec._last_time = float(rec._data[rec._kept - 1, 0])
        return rec

    @property
    def stride(self) -> int:
        """1 while every row is in memory, else the spacing of the rows kept (:meth:`kept`)."""
        return self._stride

    @property
    def complete(self) -> bool:
        """True when every row is in memory (the accessors work)."""
        return self._stride == 1

    @property
    def last_time(self) -> float | None:
        """Time of the last row appended [s] (None before the first)."""
        if self._np:
            return float(self._pending[self._np - 1, 0])
        return self._last_time

    def _rows(self) -> np.ndarray:
        self.flush()
        if self._stride != 1:
            where = f"; the file {self.path} has every row: use .all_rows(names) for them" if self.path else ""
            raise CosimError(f"recording of {self._n} rows keeps every {self._stride}th row in memory "
                             f"(bounded memory, keep_rows = {self.keep_rows}){where}, or .kept() for the "
                             f"decimated rows", path=self.path)
        return self._data[: self._kept]

    def kept(self) -> "Recording":
        """The rows in memory as a recording: ``self`` when complete, else a copy of every
        :attr:`stride`-th row (for figures; ``meta["stride"]`` says which)."""
        self.flush()
        if self._stride == 1:
            return self
        rec = Recording(self.names, self.units, aliases=self.aliases, meta=self.meta | {"stride": self._stride})
        rec._keep(self._data[: self._kept], 0)
        rec._n = self._kept
        rec._last_time = float(self._data[self._kept - 1, 0])
        return rec

    def all_rows(self, names: Sequence[str] | None = None) -> "Recording":
        """Every row of the signals ``names`` (all by default): ``self`` when complete, else read from
        the file (exact values; only those columns are held in memory)."""
        self.flush()
        if self._stride == 1:
            return self
        names = None if names is None else [self.aliases.get(n, n) for n in names if n != "time"]
        return Recording.from_csv(self.path, names)

    @property
    def data(self) -> np.ndarray:
        """All rows, ``(rows, 1 + signals)``, time first (a view)."""
        return self._rows()

    @property
    def time(self) -> np.ndarray:
        """Time of each row [s] (a view)."""
        return self._rows()[:, 0]

    def __len__(self) -> int:
        return self._n

    def __contains__(self, name: object) -> bool:
        return name in self._index or name in self.aliases or name == "time"

    def _col(self, name: str) -> int:
        if name == "time":
            return 0
        i = self._index.get(name)
        if i is None and name in self.aliases:
            i = self._index[self.aliases[name]]
        if i is None:
            raise KeyError(f"no recorded signal '{name}'"
                           f"{close_matches(name, list(self._index) + list(self.aliases))}")
        return i

    def columns(self, names: Iterable[str]) -> list[int]:
        """Indices of the named signals in a row (time is 0), e.g. for an observer's chunks."""
        return [self._col(n) for n in names]

    def __getitem__(self, name: str) -> np.ndarray:
        """Column ``name`` (a view), also by alias; KeyError with close matches if absent."""
        return self._rows()[:, self._col(name)]

    def unit(self, name: str) -> str | None:
        """Unit of signal ``name`` (or of its alias target)."""
        if name == "time":
            return "s"
        self._col(name)
        return self.units[self.aliases.get(name, name)]

    def vector(self, base: str, n: int | None = None) -> np.ndarray:
        """``(rows, n)`` array of ``base[1] .. base[n]`` (n: all consecutive elements present)."""
        cols = []
        i = 1
        while n is None or i <= n:
            name = f"{base}[{i}]"
            if name not in self:
                if n is None and cols:
                    break
                raise KeyError(f"no recorded signal '{name}'"
                               f"{close_matches(name, list(self._index) + list(self.aliases))}")
            cols.append(self._col(name))
            i += 1
        return self._rows()[:, cols]

    def select(self, names: Iterable[str]) -> np.ndarray:
        """``(rows, len(names))`` array of the named signals (a copy)."""
        return self._rows()[:, [self._col(n) for n in names]]

    def __repr__(self) -> str:
        kept = f", every {self._stride}th in memory" if self._stride != 1 else ""
        return f"Recording({len(self.names)} signals, {self._n} rows{kept}, path={self.path})"


def _read_header(f, path: Path, columns: Sequence[str] | None):
    """Header of an open signals.csv: (header fields, names, units, indices of the columns to read)."""
    first = f.readline()
    while first == "\n":
        first = f.readline()
    if not first:
        raise CosimError(f"recording {path} is empty", path=path)
    header = next(csv.reader([first.rstrip("\n")]))
    if not header or parse_header(header[0]) != ("time", "s"):
        raise CosimError(f"recording {path}: first column must be 'time [s]', got "
                         f"{header[0] if header else ''!r}", path=path)
    parsed = [parse_header(h) for h in header[1:]]
    names = [n for n, _ in parsed]
    units = [u for _, u in parsed]
    if columns is None:
        return header, names, units, list(range(len(header)))
    index = {n: i + 1 for i, n in enumerate(names)}
    missing = [c for c in columns if c not in index]
    if missing:
        raise CosimError(f"recording {path} has no column {', '.join(missing)}"
                         f"{close_matches(missing[0], names)}", path=path)
    return header, names, units, [0] + [index[c] for c in dict.fromkeys(columns)]


def _parse_rows(lines: list[str], lineno: int, ncol: int, use: list[int], path: Path) -> np.ndarray:
    """Parse CSV lines (the first is line ``lineno`` of the file; blank lines skipped) into
    ``(rows, len(use))`` floats; CosimError naming the line of a ragged row or a non-number."""
    body = [ln for ln in lines if ln != "\n"]
    if not body:
        return np.empty((0, len(use)))
    if all(ln.count(",") == ncol - 1 for ln in body):
        try:
            return np.loadtxt(io.StringIO("".join(body)), delimiter=",", ndmin=2, usecols=use)
        except ValueError:
            pass
    for k, ln in enumerate(lines, start=lineno):  # slow path: find the bad line
        if ln == "\n":
            continue
        parts = ln.rstrip("\n").split(",")
        if len(parts) != ncol:
            raise CosimError(f"recording {path}, line {k}: {len(parts)} values, expected {ncol}", path=path)
        try:
            [float(parts[i]) for i in use]
        except ValueError as exc:
            raise CosimError(f"recording {path}, line {k}: {exc}", path=path) from exc
    raise CosimError(f"recording {path}: cannot parse the data rows", path=path)


def _start_writer(path: Path, ncols: int) -> subprocess.Popen | None:
    """Start the CSV writer process; None (write inline) if it cannot start."""
    try:
        proc = subprocess.Popen([sys.executable, "-I", "-c", _WRITER, str(path), str(ncols)],
                                stdin=subprocess.PIPE, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                                start_new_session=True)
    except OSError:
        return None
    try:  # a 1 MB pipe holds several chunks: the main process does not wait on each one
        import fcntl  # optional: POSIX only (a bigger pipe is a speed-up, not a need)

        fcntl.fcntl(proc.stdin.fileno(), getattr(fcntl, "F_SETPIPE_SZ", 1031), 1 << 20)
    except (ImportError, OSError):
        pass
    return proc

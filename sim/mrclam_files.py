"""Low-level parsers for the MRCLAM text files (``sim.mrclam`` assembles them into a run).

The files are whitespace-separated numbers with ``#`` header lines (the originals use CRLF and
tabs); ``sim.mrclam`` describes each file's columns. ``read_table`` turns one file into an
``(R, ncols)`` float array plus the 1-based line number of every row; the private helpers
check integer columns, sort time series and freeze arrays read-only. Problems are reported as
``DatasetError`` with the file name and, for content errors, the 1-based line number.

Parsing is vectorised (one ``np.fromstring`` per file plus a per-line token count done on the
raw bytes); only when that fast path finds a problem is the file re-scanned line by line to
produce the precise message. Loading all of Dataset6 (~27 MB) takes well under a second.
"""
from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np

__all__ = ["DatasetError", "read_table"]


class DatasetError(Exception):
    """A dataset file is missing, unreadable, malformed or inconsistent.

    file : the file's name (e.g. ``"Robot3_Odometry.dat"``).
    line : 1-based line number of the offending line, or None for whole-file problems.
    """

    def __init__(self, file: str, message: str, line: int | None = None):
        self.file = file
        self.line = line
        self.detail = message
        where = file if line is None else f"{file} line {line}"
        super().__init__(f"{where}: {message}")


def _readonly(a: np.ndarray) -> np.ndarray:
    a = np.ascontiguousarray(a)
    a.setflags(write=False)
    return a


def _slow_scan(name: str, lines: list[str], ncols: int) -> None:
    """Re-scan line by line and raise ``DatasetError`` at the first bad data line."""
    for i, line in enumerate(lines, start=1):
        toks = line.split()
        if not toks or toks[0].startswith("#"):
            continue
        if len(toks) != ncols:
            raise DatasetError(name, f"expected {ncols} numbers, got {len(toks)}", i)
        for tok in toks:
            try:
                val = float(tok)
            except ValueError:
                raise DatasetError(name, f"could not parse {tok!r} as a number", i) from None
            if not np.isfinite(val):
                raise DatasetError(name, f"non-finite value {tok!r}", i)
    # fast and slow path disagree: should not happen, but never return silently
    raise DatasetError(name, "could not parse file")  # pragma: no cover


def read_table(path: str | Path, ncols: int, allow_empty: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """Parse a whitespace-separated numeric file with ``#`` comment lines.

    Returns ``(data (R, ncols) float, line (R,) int)`` -- ``line`` is the 1-based line number of
    each row, for error messages. Blank lines and lines whose first token starts with ``#`` are
    skipped; a file without data rows is an error unless ``allow_empty``. Raises
    ``DatasetError`` (file name + line number) for a missing/unreadable file, a line with the
    wrong number of fields, a non-numeric or non-finite field.
    """
    path = Path(path)
    name = path.name
    try:
        raw = path.read_bytes()
    except FileNotFoundError:
        raise DatasetError(name, f"file not found ({path})") from None
    except OSError as e:
        raise DatasetError(name, f"cannot read ({e.strerror or e})") from None
    try:
        text = raw.decode("ascii")
    except UnicodeDecodeError as e:
        line = raw.count(b"\n", 0, e.start) + 1
        raise DatasetError(name, "non-ASCII byte", line) from None

    b = np.frombuffer(raw, dtype=np.uint8)
    if b.size == 0:
        if allow_empty:
            return np.zeros((0, ncols)), np.zeros(0, dtype=np.int64)
        raise DatasetError(name, "file is empty")
    nl_pos = np.flatnonzero(b == 10)
    n_lines = nl_pos.size + (0 if raw.endswith(b"\n") else 1)
    nonws = b > 32  # whitespace = space and control characters (tab, CR, LF, ...)
    start = nonws.copy()
    start[1:] &= ~nonws[:-1]  # first byte of every token
    tok_pos = np.flatnonzero(start)
    tok_line = np.searchsorted(nl_pos, tok_pos)  # 0-based line of every token
    counts = np.bincount(tok_line, minlength=n_lines)
    has_tok = counts > 0
    first_tok = np.zeros(n_lines, dtype=np.int64)
    first_tok[tok_line[::-1]] = tok_pos[::-1]  # leftmost token of each line wins
    comment = has_tok & (b[first_tok] == ord("#"))
    data_line = has_tok & ~comment
    rows = np.flatnonzero(data_line)

    bad = data_line & (counts != ncols)
    if bad.any():
        i = int(np.argmax(bad))
        raise DatasetError(name, f"expected {ncols} numbers, got {int(counts[i])}", i + 1)
    if rows.size == 0:
        if allow_empty:
            return np.zeros((0, ncols)), np.zeros(0, dtype=np.int64)
        raise DatasetError(name, "no data rows")

    body = text
    com = np.flatnonzero(comment)
    if com.size:  # blank out comment lines (a handful of header lines)
        line_start = np.concatenate(([0], nl_pos + 1))
        buf = bytearray(raw)
        for i in com.tolist():
            end = int(nl_pos[i]) if i < nl_pos.size else len(raw)
            buf[int(line_start[i]):end] = b" " * (end - int(line_start[i]))
        body = buf.decode("ascii")
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            vals = np.fromstring(body, dtype=float, sep=" ")
    except ValueError:
        vals = np.zeros(0)
    if vals.size != rows.size * ncols:
        _slow_scan(name, text.split("\n"), ncols)
    data = vals.reshape(rows.size, ncols)
    fin = np.isfinite(data).all(axis=1)
    if not fin.all():
        _slow_scan(name, text.split("\n"), ncols)
    return data, rows + 1


def _int_column(name: str, data: np.ndarray, lines: np.ndarray, col: int, what: str) -> np.ndarray:
    v = data[:, col]
    iv = np.rint(v)
    bad = iv != v
    if bad.any():
        i = int(np.argmax(bad))
        raise DatasetError(name, f"{what} must be an integer, got {float(v[i])!r}", int(lines[i]))
    return iv.astype(np.int64)


def _time_sorted(data: np.ndarray) -> np.ndarray:
    """Rows sorted by column 0 (stable; a no-op for the original files, which are monotonic)."""
    t = data[:, 0]
    if t.size > 1 and np.any(t[1:] < t[:-1]):
        data = data[np.argsort(t, kind="stable")]
    return data

"""Reading traces for `monitor`: CSV files, directories of CSVs, and `.npz` batches.

A CSV has a header of signal names (any order, extra columns ignored) and one row per step; an
optional `time` or `k` column must read 0, 1, 2, ...  An `.npz` holds `traces` of shape
`[batch, time, signal]` and `signals` (the column names), optionally `names` (one per trace).
Every problem is a one-line `StlsynthError` naming the file and line.  Files are streamed and
only the steps the spec needs at time 0 (horizon + 1) are read, so a long trace costs no more
than a short one; what is held at once is bounded by `limits.MAX_ELEMENTS`.
"""

from __future__ import annotations

import csv
import math
import zipfile
import zlib
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .errors import Span, StlsynthError
from .files import os_reason
from .limits import MAX_ELEMENTS


@dataclass(frozen=True)
class TraceSet:
    """Traces sharing one column layout: `data` is `[batch, time, signal]` float64."""

    names: list[str]  # one per trace (file name or index)
    signals: list[str]
    data: np.ndarray
    lines: list[list[int]] | None = None  # CSV line of each step, per trace (for messages)
    files: list[str] | None = None
    batch: bool = False  # from a directory or an .npz (reported as a batch even if it holds one)

    def require_finite(self, used: list[str]) -> None:
        """Missing, NaN or infinite values in the columns a spec reads are errors."""
        for name in used:
            if name not in self.signals:
                raise StlsynthError(f"the trace has no column `{name}` (it has: {', '.join(self.signals)})",
                                    file=self.files[0] if self.files else None)
            col = self.data[:, :, self.signals.index(name)]
            bad = np.argwhere(~np.isfinite(col))
            if bad.size:
                b, t = (int(v) for v in bad[0])
                file = self.files[b] if self.files else self.names[b]
                span = Span(self.lines[b][t], 0) if self.lines else None
                raise StlsynthError(f"missing or non-finite value in column `{name}` at step {t}",
                                    file=file, span=span)


def read_csv(path: Path, rows: int | None = None,
             count: bool = False) -> tuple[list[str], np.ndarray, list[int], int | None]:
    """(header, values [steps, columns], CSV line of each step, number of data rows).

    The file is streamed: only the first `rows` data rows (a spec at time 0 reads horizon + 1) are
    parsed and checked; the rest is not read at all unless `count` asks for the total number of
    rows (counted, not parsed).  The count is None when the rest was not read."""
    try:
        with open(path, newline="", encoding="utf-8-sig") as fh:
            return _read_rows(path, csv.reader(fh), rows, count)
    except FileNotFoundError:
        raise StlsynthError("no such file", file=str(path)) from None
    except OSError as exc:
        raise StlsynthError(f"cannot read CSV: {os_reason(exc)}", file=str(path)) from None
    except (UnicodeDecodeError, csv.Error, ValueError) as exc:
        raise StlsynthError(f"cannot read CSV: {exc}", file=str(path)) from None


def _nonblank(reader):
    """(1-based row number, row) of the rows holding something."""
    for i, r in enumerate(reader):
        if r and any(c.strip() for c in r):
            yield i + 1, r


def _read_rows(path: Path, reader, rows: int | None, count: bool):
    it = _nonblank(reader)
    first = next(it, None)
    if first is None:
        raise StlsynthError("empty CSV: expected a header of signal names", file=str(path))
    header = [h.strip() for h in first[1]]
    if len(set(header)) != len(header):
        dup = next(h for h in header if header.count(h) > 1)
        raise StlsynthError(f"duplicate column `{dup}` in the header", file=str(path), span=Span(1, 0))
    # rows kept at once: the horizon's (checked up front) or, reading everything, up to the limit
    most = MAX_ELEMENTS.value // max(len(header), 1)
    if rows is not None:
        MAX_ELEMENTS.check(rows * len(header), f"the size of the steps needed ({rows} x {len(header)} columns)",
                           file=str(path))
    values: list[list[float]] = []
    lines: list[int] = []
    for line, row in it:
        if rows is not None and len(values) == rows:
            break
        if len(values) == most:
            MAX_ELEMENTS.check((most + 1) * len(header), "the size of the trace", file=str(path))
        if len(row) != len(header):
            raise StlsynthError(f"expected {len(header)} values, found {len(row)}", file=str(path),
                                span=Span(line, 0))
        vals = []
        for c, cell in enumerate(row):
            try:  # an empty cell is a missing value: an error only if the spec reads that column
                vals.append(float(cell) if cell.strip() else math.nan)
            except ValueError:
                raise StlsynthError(f"non-numeric value `{cell.strip()}` in column `{header[c]}`",
                                    file=str(path), span=Span(line, 0)) from None
        values.append(vals)
        lines.append(line)
    else:
        line = None  # the file ended: everything was read
    total = len(values)
    if line is not None:  # stopped early, at the row `line` (not parsed)
        total = len(values) + 1 + sum(1 for _ in it) if count else None
    data = np.array(values, dtype=np.float64).reshape(len(values), len(header))
    for tcol in ("time", "k"):
        if tcol in header:
            col = data[:, header.index(tcol)]
            bad = np.nonzero(col != np.arange(len(col)))[0]
            if bad.size:
                i = int(bad[0])
                raise StlsynthError(f"column `{tcol}` must read 0, 1, 2, ...; found {col[i]:g} at step {i}",
                                    file=str(path), span=Span(lines[i], 0))
    return header, data, lines, total


# What a damaged archive can raise from zipfile/numpy (bad CRC, truncation, odd zip features).
_NPZ_ERRORS = (OSError, ValueError, TypeError, KeyError, EOFError, zipfile.BadZipFile, zlib.error,
               NotImplementedError, RuntimeError)


def load_traces(path: str | Path, rows: int | None = None) -> TraceSet:
    """Load a CSV file, a directory of CSV files (sorted by name) or an `.npz` batch.

    `rows`: the steps the caller needs (horizon + 1); later steps are not read (a trace shorter
    than that is returned as it is, for the caller's error)."""
    path = Path(path)
    if path.is_dir():
        return _load_directory(path, rows)
    if path.suffix == ".npz":
        return _load_npz(path, rows)
    if not path.exists():
        raise StlsynthError("no such file", file=str(path))
    header, values, lines, _ = read_csv(path, rows)
    return TraceSet([path.name], header, values[None], [lines], [str(path)])


def _load_directory(path: Path, rows: int | None) -> TraceSet:
    files = sorted(path.glob("*.csv"))
    if not files:
        raise StlsynthError("directory holds no .csv traces", file=str(path))
    loaded, held = [], 0
    for f in files:
        loaded.append(read_csv(f, rows, count=True))
        held += loaded[-1][1].size
        MAX_ELEMENTS.check(held, f"the size of the traces in the directory (up to {f.name})", file=str(path))
    # Columns every file has (extra columns are ignored); all traces need the same length.
    signals = [c for c in loaded[0][0] if all(c in hdr for hdr, *_ in loaded)]
    steps = loaded[0][3]
    for f, (hdr, vals, _, total) in zip(files, loaded):
        if total != steps:
            raise StlsynthError(f"all traces in a directory need the same length "
                                f"({files[0].name} has {steps} steps, this one {total})", file=str(f))
    data = np.stack([vals[:, [hdr.index(s) for s in signals]] for hdr, vals, *_ in loaded])
    return TraceSet([f.name for f in files], signals, data, [l for _, _, l, _ in loaded],
                    [str(f) for f in files], batch=True)


def _load_npz(path: Path, rows: int | None) -> TraceSet:
    try:
        z = np.load(path, allow_pickle=False)
        if not isinstance(z, np.lib.npyio.NpzFile):
            raise StlsynthError("not an .npz archive (expected arrays `traces` and `signals`)",
                                file=str(path))
        with z:
            if "traces" not in z or "signals" not in z:
                raise StlsynthError("an .npz trace batch needs arrays `traces` [batch, time, signal] "
                                    "and `signals` (column names)", file=str(path))
            signals = [str(s) for s in _small_member(z, "signals", path)]
            names = [str(n) for n in _small_member(z, "names", path)] if "names" in z else None
            data = _traces_member(z, path, len(signals), rows)
    except StlsynthError:
        raise
    except FileNotFoundError:
        raise StlsynthError("no such file", file=str(path)) from None
    except _NPZ_ERRORS as exc:
        raise StlsynthError(f"cannot read .npz: {exc or type(exc).__name__}", file=str(path)) from None
    if len(set(signals)) != len(signals):
        dup = next(s for s in signals if signals.count(s) > 1)
        raise StlsynthError(f"duplicate signal `{dup}` in `signals`", file=str(path))
    if names is not None and len(names) != data.shape[0]:
        raise StlsynthError(f"`names` has {len(names)} entries for {data.shape[0]} traces", file=str(path))
    names = names or [f"{path.name}[{i}]" for i in range(data.shape[0])]
    return TraceSet(names, signals, data, None, [f"{path}[{i}]" for i in range(data.shape[0])],
                    batch=True)


def _member_header(z, key: str):
    """(open member file, shape, fortran_order, dtype) of `key` in the archive, header read only."""
    fh = z.zip.open(key + ".npy" if key + ".npy" in z.zip.namelist() else key)
    version = np.lib.format.read_magic(fh)
    if version == (1, 0):
        shape, fortran, dtype = np.lib.format.read_array_header_1_0(fh)
    elif version == (2, 0):
        shape, fortran, dtype = np.lib.format.read_array_header_2_0(fh)
    else:
        raise ValueError(f"unsupported .npy format version {version}")
    return fh, shape, fortran, dtype


def _small_member(z, key: str, path: Path) -> np.ndarray:
    """A names array (`signals`, `names`), its size checked before it is read."""
    fh, shape, _, _ = _member_header(z, key)
    fh.close()
    MAX_ELEMENTS.check(math.prod(shape), f"the size of `{key}`", file=str(path))
    if len(shape) != 1:
        raise StlsynthError(f"`{key}` must be a 1-D array of names, got shape {tuple(shape)}", file=str(path))
    return np.asarray(z[key])


def _traces_member(z, path: Path, width: int, rows: int | None) -> np.ndarray:
    """`traces` as float64 [batch, min(time, rows), signal]: the shape is checked from the header,
    and of each trace only the first `rows` steps are kept (the rest is read past in chunks)."""
    fh, shape, fortran, dtype = _member_header(z, "traces")
    with fh:
        if len(shape) != 3 or shape[2] != width or shape[0] == 0:
            raise StlsynthError(f"`traces` must be [batch >= 1, time, {width}], got {tuple(shape)}",
                                file=str(path))
        if dtype.kind not in "biuf" or dtype.hasobject:
            raise StlsynthError(f"`traces` must hold real numbers, not {dtype}", file=str(path))
        B, T, S = shape
        keep = T if rows is None else min(T, rows)
        MAX_ELEMENTS.check(B * (T if fortran else keep) * S,
                           f"the size of the part of `traces` {tuple(shape)} needed", file=str(path))
        if fortran:  # rare (np.savez writes C order): the whole array, within the limit just checked
            return np.asarray(z["traces"], dtype=np.float64)[:, :keep]
        out = np.empty((B, keep, S))
        size = dtype.itemsize
        for b in range(B):
            out[b] = np.frombuffer(_read_exactly(fh, keep * S * size), dtype=dtype).reshape(keep, S)
            skip = (T - keep) * S * size
            while skip:
                skip -= len(_read_exactly(fh, min(skip, 1 << 20)))
        return out


def _read_exactly(fh, n: int) -> bytes:
    buf = fh.read(n)
    if len(buf) != n:
        raise ValueError("the `traces` array is truncated")
    return buf

"""Reading traces for `monitor`: CSV files, directories of CSVs, and `.npz` batches.

A CSV has a header of signal names (any order, extra columns ignored) and one row per step; an
optional `time` or `k` column must read 0, 1, 2, ...  An `.npz` holds `traces` of shape
`[batch, time, signal]` and `signals` (the column names), optionally `names` (one per trace).
Every problem is a one-line `StlsynthError` naming the file and line.
"""

from __future__ import annotations

import csv
import math
import zipfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .errors import Span, StlsynthError
from .files import os_reason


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


def read_csv(path: Path) -> tuple[list[str], np.ndarray, list[int]]:
    try:
        with open(path, newline="", encoding="utf-8-sig") as fh:
            rows = list(csv.reader(fh))
    except FileNotFoundError:
        raise StlsynthError("no such file", file=str(path)) from None
    except OSError as exc:
        raise StlsynthError(f"cannot read CSV: {os_reason(exc)}", file=str(path)) from None
    except (UnicodeDecodeError, csv.Error, ValueError) as exc:
        raise StlsynthError(f"cannot read CSV: {exc}", file=str(path)) from None
    rows = [(i + 1, r) for i, r in enumerate(rows) if r and any(c.strip() for c in r)]
    if not rows:
        raise StlsynthError("empty CSV: expected a header of signal names", file=str(path))
    _, header = rows[0]
    header = [h.strip() for h in header]
    if len(set(header)) != len(header):
        dup = next(h for h in header if header.count(h) > 1)
        raise StlsynthError(f"duplicate column `{dup}` in the header", file=str(path), span=Span(1, 0))
    values = np.empty((len(rows) - 1, len(header)))
    for r, (line, row) in enumerate(rows[1:]):
        if len(row) != len(header):
            raise StlsynthError(f"expected {len(header)} values, found {len(row)}", file=str(path),
                                span=Span(line, 0))
        for c, cell in enumerate(row):
            try:  # an empty cell is a missing value: an error only if the spec reads that column
                v = float(cell) if cell.strip() else math.nan
            except ValueError:
                raise StlsynthError(f"non-numeric value `{cell.strip()}` in column `{header[c]}`",
                                    file=str(path), span=Span(line, 0)) from None
            values[r, c] = v
    for tcol in ("time", "k"):
        if tcol in header:
            col = values[:, header.index(tcol)]
            bad = np.nonzero(col != np.arange(len(col)))[0]
            if bad.size:
                i = int(bad[0])
                raise StlsynthError(f"column `{tcol}` must read 0, 1, 2, ...; found {col[i]:g} at step {i}",
                                    file=str(path), span=Span(rows[i + 1][0], 0))
    return header, values, [line for line, _ in rows[1:]]


# What a damaged archive can raise from zipfile/numpy (bad CRC, truncation, odd zip features).
_NPZ_ERRORS = (OSError, ValueError, TypeError, KeyError, EOFError, zipfile.BadZipFile,
               NotImplementedError, RuntimeError)


def _load_npz(path: Path) -> TraceSet:
    try:
        z = np.load(path, allow_pickle=False)
        if not isinstance(z, np.lib.npyio.NpzFile):
            raise StlsynthError("not an .npz archive (expected arrays `traces` and `signals`)",
                                file=str(path))
        with z:
            if "traces" not in z or "signals" not in z:
                raise StlsynthError("an .npz trace batch needs arrays `traces` [batch, time, signal] "
                                    "and `signals` (column names)", file=str(path))
            raw = z["traces"]
            if raw.dtype.kind not in "biuf":
                raise StlsynthError(f"`traces` must hold real numbers, not {raw.dtype}", file=str(path))
            data = np.asarray(raw, dtype=np.float64)
            signals = _names(z["signals"], "signals", path)
            names = _names(z["names"], "names", path) if "names" in z else None
    except StlsynthError:
        raise
    except FileNotFoundError:
        raise StlsynthError("no such file", file=str(path)) from None
    except _NPZ_ERRORS as exc:
        raise StlsynthError(f"cannot read .npz: {exc or type(exc).__name__}", file=str(path)) from None
    if data.ndim != 3 or data.shape[2] != len(signals) or data.shape[0] == 0:
        raise StlsynthError(f"`traces` must be [batch >= 1, time, {len(signals)}], got {data.shape}",
                            file=str(path))
    if len(set(signals)) != len(signals):
        dup = next(s for s in signals if signals.count(s) > 1)
        raise StlsynthError(f"duplicate signal `{dup}` in `signals`", file=str(path))
    if names is not None and len(names) != data.shape[0]:
        raise StlsynthError(f"`names` has {len(names)} entries for {data.shape[0]} traces", file=str(path))
    names = names or [f"{path.name}[{i}]" for i in range(data.shape[0])]
    return TraceSet(names, signals, data, None, [f"{path}[{i}]" for i in range(data.shape[0])],
                    batch=True)


def _names(arr: np.ndarray, what: str, path: Path) -> list[str]:
    if arr.ndim != 1:
        raise StlsynthError(f"`{what}` must be a 1-D array of names, got shape {arr.shape}", file=str(path))
    return [str(s) for s in arr]


def load_traces(path: str | Path) -> TraceSet:
    """Load a CSV file, a directory of CSV files (sorted by name) or an `.npz` batch."""
    path = Path(path)
    if path.is_dir():
        files = sorted(path.glob("*.csv"))
        if not files:
            raise StlsynthError("directory holds no .csv traces", file=str(path))
        loaded = [read_csv(f) for f in files]
        # Columns every file has (extra columns are ignored); all traces need the same length.
        signals = [c for c in loaded[0][0] if all(c in hdr for hdr, _, _ in loaded)]
        steps = loaded[0][1].shape[0]
        for f, (hdr, vals, _) in zip(files, loaded):
            if vals.shape[0] != steps:
                raise StlsynthError(f"all traces in a directory need the same length "
                                    f"({files[0].name} has {steps} steps, this one {vals.shape[0]})",
                                    file=str(f))
        data = np.stack([vals[:, [hdr.index(s) for s in signals]] for hdr, vals, _ in loaded])
        return TraceSet([f.name for f in files], signals, data, [l for *_, l in loaded],
                        [str(f) for f in files], batch=True)
    if path.suffix == ".npz":
        return _load_npz(path)
    if not path.exists():
        raise StlsynthError("no such file", file=str(path))
    header, values, lines = read_csv(path)
    return TraceSet([path.name], header, values[None], [lines], [str(path)])

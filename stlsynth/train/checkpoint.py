"""Self-contained controller checkpoints: `controller.pt`.

A checkpoint holds only tensors and plain data (str, int, float, bool, list, dict), so it loads
with `torch.load(weights_only=True)` -- loading never executes pickled code.  It carries the
task, model and spec *texts* (a checkpoint still simulates and verifies after the files change
or move), the controller architecture and weights, and the training state for `--resume`.
Writes are atomic: a temporary file in the same folder, then a rename.

A checkpoint is untrusted input: `load_checkpoint` validates all of it against a schema (types,
shapes, finite tensors, a parameter count computed from the architecture before anything is
allocated) and reports anything else as one line, so no later code sees a malformed one.
"""

from __future__ import annotations

import io
import json
import math
import os
import pickle
import re
import warnings
from pathlib import Path
from typing import Annotated, Any, Literal

import numpy as np
import torch
from pydantic import AfterValidator, BaseModel, ConfigDict, Field, ValidationError, model_validator

from .. import __version__
from ..atomic import atomic_write
from ..errors import StlsynthError

FORMAT = "stlsynth-controller"
VERSION = 1
MAX_PARAMETERS = 10**8  # 800 MB of float64 weights: far beyond any controller stlsynth trains


# ----------------------------------------------------------------------------- the schema

def _vector(t: Any) -> torch.Tensor:
    if not isinstance(t, torch.Tensor) or t.layout != torch.strided:
        raise ValueError("not a tensor")
    if t.ndim != 1:
        raise ValueError(f"not a vector (shape {list(t.shape)})")
    if not t.is_floating_point():
        raise ValueError(f"not floating point ({t.dtype})")
    if t.numel() > MAX_PARAMETERS:
        raise ValueError(f"{t.numel()} entries (the limit is {MAX_PARAMETERS})")
    if not bool(torch.isfinite(t).all()):
        raise ValueError("not finite")
    return t


def _not_nan(x: float) -> float:
    if math.isnan(x):
        raise ValueError("NaN")
    return x


def _finite(x: float) -> float:
    if not math.isfinite(x):
        raise ValueError("not finite")
    return x


def rng_from_state(text: str) -> np.random.Generator:
    """The numpy Generator whose bit-generator state is the JSON `text` (as checkpoints store it)."""
    try:
        state = json.loads(text)
        rng = np.random.default_rng()
        rng.bit_generator.state = state
    except Exception:  # any malformed state: wrong generator, missing keys, bad types
        raise ValueError("not a random generator state") from None
    return rng


def _rng_text(text: str) -> str:
    rng_from_state(text)
    return text


def _json_object(text: str) -> str:
    try:
        value = json.loads(text or "{}")
    except (ValueError, RecursionError):
        raise ValueError("not JSON") from None
    if not isinstance(value, dict):
        raise ValueError("not a JSON object")
    return text


Vector = Annotated[Any, AfterValidator(_vector)]
NonNegative = Annotated[int, Field(ge=0)]
NotNaN = Annotated[float, AfterValidator(_not_nan)]
Finite = Annotated[float, AfterValidator(_finite)]


class _Model(BaseModel):
    model_config = ConfigDict(strict=True, extra="allow", arbitrary_types_allowed=True)


class ControllerInfo(_Model):
    kind: Literal["mlp", "open_loop"]
    states: list[str] = Field(min_length=1)
    actions: list[str] = Field(min_length=1)
    horizon: int = Field(ge=1)
    hidden: list[Annotated[int, Field(ge=1)]] | None = None
    time_input: Literal["raw", "normalized", "none"] | None = None
    architecture: list[int] | None = None
    activation: Literal["tanh", "relu", "softplus"] = "tanh"  # absent in older checkpoints: tanh
    # the input map x = (s - center) / scale; absent: raw states (and in older checkpoints)
    input_center: list[Finite] | None = None
    input_scale: list[Annotated[Finite, Field(gt=0)]] | None = None

    @model_validator(mode="after")
    def _architecture(self):
        if (self.input_center is None) != (self.input_scale is None):
            raise ValueError("`input_center` and `input_scale` come together")
        if self.input_center is not None and not (len(self.input_center) == len(self.input_scale or [])
                                                  == len(self.states)):
            raise ValueError(f"`input_center` and `input_scale` need one value per state ({len(self.states)})")
        if self.kind == "mlp":
            if self.hidden is None or self.time_input is None:
                raise ValueError("an MLP controller needs `hidden` and `time_input`")
            if self.architecture is not None and self.architecture != self.widths():
                raise ValueError(f"`architecture` {self.architecture} does not match `hidden` {self.hidden}")
        return self

    def widths(self) -> list[int]:
        n_in = len(self.states) + (0 if self.time_input == "none" else 1)
        return [n_in, *(self.hidden or []), len(self.actions)]

    def n_parameters(self) -> int:
        """The parameter count of this architecture (plain integers: nothing is allocated)."""
        if self.kind == "open_loop":
            return self.horizon * len(self.actions)
        w = self.widths()
        return sum(i * o + o for i, o in zip(w[:-1], w[1:]))


class Text(_Model):
    path: str
    text: str


class Training(_Model):
    theta_current: Vector
    adam_m: Vector
    adam_v: Vector
    best_theta: Vector
    smooth_m: Vector | None = None
    smooth_v: Vector | None = None
    iteration: NonNegative
    robustness: NotNaN
    best_robustness: NotNaN
    best_iteration: NonNegative = 0
    initial_robustness: float  # NaN: not evaluated yet
    updates: dict[Literal["waypoint", "critical", "smooth"], NonNegative]
    rejected_steps: NonNegative
    rejected_smooth: NonNegative = 0
    restarts: NonNegative = 0
    since_best: NonNegative = 0
    stall_streak: NonNegative = 0
    reinits: NonNegative = 0
    stall_anchor: NotNaN = -math.inf
    attempt_start: NonNegative = 1
    attempt_best: NotNaN = -math.inf
    attempt_best_iteration: NonNegative = 0
    warm_start: str = ""  # JSON of the warm start's summary ("" for none)
    warm_start_restarts: Annotated[int, Field(ge=-1)] = -1  # stall actions when it ran (-1: none)
    warm_start_attempt: Annotated[int, Field(ge=-1)] = -1   # `reinits` when it ran (-1: none)
    attempt_peak: NotNaN = -math.inf
    attempt_peak_theta: Vector | None = None
    polished_best: NotNaN = -math.inf  # the attempt's peak when its latest polish ran
    polishes: NonNegative = 0
    done: bool
    elapsed_s: Annotated[Finite, Field(ge=0)]
    rng: Annotated[str, AfterValidator(_rng_text)]

    @model_validator(mode="after")
    def _complete(self):
        if set(self.updates) != {"waypoint", "critical", "smooth"}:
            raise ValueError("`updates` needs waypoint, critical and smooth counts")
        if (self.smooth_m is None) != (self.smooth_v is None):
            raise ValueError("`smooth_m` and `smooth_v` come together")
        return self


class Checkpoint(_Model):
    controller: ControllerInfo
    theta: Vector
    task: Text
    model: Text
    spec: Text
    params: dict[str, Finite]
    overrides: Annotated[str, AfterValidator(_json_object)] = "{}"
    training: Training | None = None
    reproducible: bool = False  # trained in reproducible mode (absent in older checkpoints: no)

    @model_validator(mode="after")
    def _sizes(self):
        n = self.controller.n_parameters()
        if n > MAX_PARAMETERS:
            raise ValueError(f"the controller would have {n} parameters (the limit is {MAX_PARAMETERS})")
        vectors = {"theta": self.theta}
        if self.training is not None:
            t = self.training
            vectors.update({f"training.{k}": getattr(t, k) for k in
                            ("theta_current", "adam_m", "adam_v", "best_theta", "smooth_m", "smooth_v",
                             "attempt_peak_theta")
                            if getattr(t, k) is not None})
        for key, v in vectors.items():
            if v.numel() != n:
                raise ValueError(f"`{key}` has {v.numel()} weights for a controller with {n}")
        return self


def _describe(exc: ValidationError) -> str:
    err = exc.errors()[0]
    loc = ".".join(str(p) for p in err["loc"])
    if err["type"] == "missing":
        return f"missing `{loc}`"
    msg = err["msg"].removeprefix("Value error, ")
    return f"`{loc}`: {msg}" if loc else msg


def validate(data: dict, file: str | None = None) -> None:
    """Raise a one-line "damaged checkpoint" error unless `data` is a well-formed checkpoint."""
    try:
        Checkpoint.model_validate(data)
    except ValidationError as exc:
        raise StlsynthError(f"damaged checkpoint: {_describe(exc)}", file=file) from None


# ------------------------------------------------------------------------------ save / load

def _non_finite(obj, where: str = "") -> str | None:
    """The key of the first floating-point tensor in `obj` with a NaN or infinity, else None."""
    if isinstance(obj, torch.Tensor):
        return where if obj.is_floating_point() and not bool(torch.isfinite(obj).all()) else None
    if isinstance(obj, dict):
        for k, v in obj.items():
            found = _non_finite(v, f"{where}.{k}" if where else str(k))
            if found is not None:
                return found
    return None


def save_checkpoint(path: str | Path, payload: dict, before_replace=None) -> None:
    """Write a checkpoint atomically; refuses non-finite tensors (stlsynth could not load them).
    `before_replace` runs when the new file is complete, just before it replaces `path`."""
    path = Path(path)
    bad = _non_finite(payload)
    if bad is not None:
        raise StlsynthError(f"refusing to write a checkpoint whose `{bad}` is not finite", file=str(path))
    data = {"format": FORMAT, "version": VERSION, "stlsynth_version": __version__,
            "torch_version": str(torch.__version__), **payload}
    buf = io.BytesIO()  # serialise first, so a failed write is an OSError of the file itself
    torch.save(data, buf)

    def write(tmp: Path) -> None:
        with open(tmp, "wb") as fh:
            fh.write(buf.getbuffer())
            fh.flush()
            os.fsync(fh.fileno())
    atomic_write(path, write, before_replace)


def _read(path: Path):
    try:
        with warnings.catch_warnings():  # torch's remarks on a garbled file ("pickle protocol 175")
            warnings.simplefilter("ignore")  # are not the user's business: the error below is
            return torch.load(path, map_location="cpu", weights_only=True)
    except pickle.UnpicklingError as exc:
        # a planted global or object construction is refused as such; anything else is garbage
        m = re.search(r"GLOBAL ([\w.]+)", str(exc))
        if m is None and not re.search(r"Can only (create new object|build)", str(exc)):
            raise StlsynthError(f"not a stlsynth checkpoint (cannot be read: {type(exc).__name__})",
                                file=str(path)) from None
        what = f"it references `{m.group(1)}`" if m else "it holds objects other than tensors and plain data"
        raise StlsynthError(f"refusing to load: {what}, and loading it could run arbitrary code "
                            f"(not a stlsynth checkpoint, or a tampered one)", file=str(path)) from None
    except Exception as exc:  # truncated or garbled: torch's readers fail in many ways
        raise StlsynthError(f"not a stlsynth checkpoint (cannot be read: {type(exc).__name__})",
                            file=str(path)) from None


def load_checkpoint(path: str | Path) -> dict:
    """The checkpoint's contents, or a clear error for anything that is not a valid checkpoint."""
    path = Path(path)
    if not path.exists():
        raise StlsynthError("no such file", file=str(path))
    data = _read(path)
    if not isinstance(data, dict) or data.get("format") != FORMAT:
        raise StlsynthError("not a stlsynth controller checkpoint", file=str(path))
    version = data.get("version")
    if not isinstance(version, int) or version > VERSION or version < 1:
        raise StlsynthError(f"checkpoint format version {version!r} is not supported by this stlsynth "
                            f"({__version__} reads version {VERSION}); upgrade stlsynth", file=str(path))
    validate(data, str(path))
    return data

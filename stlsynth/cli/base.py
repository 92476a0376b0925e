"""The application object and what every command shares: the error guard, option parsing,
the choices of enumerated options.

User errors are `StlsynthError`s, printed as one located line (plus the offending source line)
with exit code 1; no traceback reaches the user.  Exit 2 means "ran, but not satisfied" (train,
verify), 130 an interrupt, 70 a bug in stlsynth.  Heavy imports (torch) happen inside the
commands that need them, so `check` stays fast.
"""

from __future__ import annotations

import functools
import math
import os
import sys
from enum import Enum, StrEnum

import typer
from typer.core import TyperGroup

from .. import __version__
from ..errors import StlsynthError
from ..files import os_error

INTERNAL_ERROR = 70  # EX_SOFTWARE: a bug in stlsynth, never the user's input


def _fail(message: str) -> None:
    print(message, file=sys.stderr)
    raise typer.Exit(1)


def internal_error(exc: BaseException) -> None:
    """The last resort: one line (the traceback only with STLSYNTH_DEBUG=1) and exit 70."""
    if os.environ.get("STLSYNTH_DEBUG", "") not in ("", "0"):
        import traceback
        traceback.print_exception(exc, file=sys.stderr)
    message = " ".join(str(exc).split())  # one line, whatever the exception says
    if len(message) > 300:
        message = message[:300] + "..."
    print(f"stlsynth: internal error: {type(exc).__name__}{': ' + message if message else ''} "
          "(set STLSYNTH_DEBUG=1 for the traceback)", file=sys.stderr)
    raise typer.Exit(INTERNAL_ERROR)


def user_errors(fn):
    """Turn user errors (and Ctrl-C) into a one-line message and a non-zero exit.

    An OSError the commands did not report themselves (a read-only folder, a full disk) names
    its file and exits 1 too; anything else is a bug: `internal_error`'s one line.
    """

    @functools.wraps(fn)
    def wrapper(*args, **kwargs):
        try:
            return fn(*args, **kwargs)
        except StlsynthError as exc:
            _fail(str(exc))
        except OSError as exc:
            _fail(str(os_error(exc)))
        except KeyboardInterrupt:
            print("stlsynth: interrupted", file=sys.stderr)
            raise typer.Exit(130) from None
        except (typer.Exit, typer.Abort, typer.TyperException):
            raise  # click's own control flow (typer.Exit is a RuntimeError)
        except Exception as exc:
            internal_error(exc)
    return wrapper


class _Group(TyperGroup):
    """A bad value of an enumerated option (see `choice`) is a user error like any other: one
    line and exit 1.  (Typer's own usage error would exit 2, which here means "not satisfied".)"""

    def invoke(self, ctx):
        try:
            return super().invoke(ctx)
        except StlsynthError as exc:  # raised while the command's options were parsed
            _fail(str(exc))


app = typer.Typer(add_completion=False, no_args_is_help=True, pretty_exceptions_enable=False, cls=_Group,
                  help="Synthesize neural-network feedback controllers for DT-STL tasks.")


def _version(value: bool) -> None:
    if value:
        print(f"stlsynth {__version__}")
        raise typer.Exit()


@app.callback()
def _main(version: bool = typer.Option(False, "--version", callback=_version, is_eager=True,
                                       help="Print the version and exit.")) -> None:
    pass


# ------------------------------------------------------------------ enumerated options

class DType(StrEnum):
    float32 = "float32"
    float64 = "float64"

    @property
    def torch(self):
        import torch
        return getattr(torch, self.value)


class EngineName(StrEnum):
    auto = "auto"
    numba = "numba"
    torch = "torch"


class Algorithm(StrEnum):
    dropout = "dropout"
    standard = "standard"


class Semantics(StrEnum):
    exact = "exact"
    lb4tl = "lb4tl"
    logsumexp = "logsumexp"


class Backend(StrEnum):  # stlsynth.backends.BACKENDS
    local = "local"
    ray = "ray"


BACKEND_HELP = "local | ray: where the parallel work runs (ray: pip install 'stlsynth\\[ray]')."
ADDRESS_HELP = ("The Ray cluster for --backend ray, HOST:PORT (default: RAY_ADDRESS, else a Ray instance "
                "started for this call and stopped after it).")


class ExportFormat(StrEnum):  # stlsynth.export.FORMATS
    onnx = "onnx"
    torchscript = "torchscript"
    json = "json"


def _alternatives(values: list[str]) -> str:
    return values[0] if len(values) == 1 else ", ".join(values[:-1]) + " or " + values[-1]


def choice(kind: type[Enum], default, flag: str, help: str):
    """A typer option taking one of `kind`'s values (listed by --help); the command receives the
    member.  Any other value: `FLAG must be A, B or C, got `X`` and exit 1."""
    values = [m.value for m in kind]

    def parse(value):
        if isinstance(value, kind):
            return value
        try:
            return kind(value)
        except ValueError:
            raise StlsynthError(f"{flag} must be {_alternatives(values)}, got `{value}`") from None
    return typer.Option(default.value if isinstance(default, Enum) else default, flag, parser=parse,
                        metavar="[" + "|".join(values) + "]", help=help)


# ------------------------------------------------------------------ option values

def parse_params(items: list[str] | None) -> dict[str, float]:
    """`["K=500", "r=0.5"]` -> {"K": 500.0, "r": 0.5}."""
    out: dict[str, float] = {}
    for item in items or []:
        name, sep, value = item.partition("=")
        try:
            if not sep or not name.strip():
                raise ValueError
            out[name.strip()] = float(value)
            if not math.isfinite(out[name.strip()]):
                raise ValueError
        except ValueError:
            raise StlsynthError(f"--param expects NAME=NUMBER (finite), got `{item}`") from None
    return out


def parse_sets(items: list[str] | None) -> dict:
    """`["train.N1=60", "train.waypoints.enabled=false"]` -> nested overrides (TOML values)."""
    import tomllib
    out: dict = {}
    for item in items or []:
        key, sep, raw = item.partition("=")
        parts = [p.strip() for p in key.split(".")]
        if not sep or not all(parts):
            raise StlsynthError(f"--set expects SECTION.KEY=VALUE, got `{item}`")
        try:
            value = tomllib.loads(f"v = {raw.strip()}")["v"]
        except tomllib.TOMLDecodeError:
            value = raw.strip()  # a bare word: a string
        node = out
        for p in parts[:-1]:
            node = node.setdefault(p, {})
            if not isinstance(node, dict):
                raise StlsynthError(f"--set: `{key}` conflicts with another --set")
        node[parts[-1]] = value
    return out


def reproducible_option():
    """`--reproducible/--native`, shared by the commands that compile kernels (default:
    STLSYNTH_REPRODUCIBLE, else stlsynth.reproducible.DEFAULT)."""
    return typer.Option(None, "--reproducible/--native",
                        help="--reproducible: portable CPU code (generic numba kernels, torch's DEFAULT "
                             "kernels, MKL's and OpenBLAS's reproducible paths, one BLAS thread), so a seeded run "
                             "gives the same numbers on another x86-64 machine with the same versions (README, "
                             "\"Reproducibility across machines\"). Default: STLSYNTH_REPRODUCIBLE=1/0, else native.")


def use_reproducible(flag: bool | None) -> bool:
    """Resolve `--reproducible/--native` and, when on, pin this process's CPU code paths.

    The first thing a command does: the pins only hold before torch, numpy or numba load.  Asked
    for (flag or STLSYNTH_REPRODUCIBLE), a process that cannot be pinned is an error; on only by
    `reproducible.DEFAULT` (a library caller that loaded numpy first), it runs native and says so."""
    from .. import reproducible
    on = reproducible.requested(flag)
    if on:
        try:
            reproducible.enable()
        except reproducible.NotReproducible as exc:
            if flag is not None or os.environ.get(reproducible.ENV, "").strip():
                raise
            print(f"stlsynth: note: running native: {exc.message}", file=sys.stderr)
            return False
    return on


def check_time_limit(seconds: float | None) -> None:
    """`--time-limit` (train and sweep): a positive, finite number of seconds."""
    import math
    if seconds is not None and not (math.isfinite(seconds) and seconds > 0):
        raise StlsynthError(f"--time-limit must be a positive number of seconds, got {seconds:g}")


def torch_device(name: str):
    """`--device`: cpu, cuda or cuda:N, and CUDA only where it is available."""
    import torch
    if name not in ("cpu", "cuda") and not name.startswith("cuda:"):
        raise StlsynthError(f"--device must be cpu or cuda, got `{name}`")
    if name.startswith("cuda") and not torch.cuda.is_available():
        raise StlsynthError("--device cuda: CUDA is not available on this machine")
    return torch.device(name)


def refuse_existing(path, force: bool) -> None:
    """An output file is never overwritten without --force."""
    if path is not None and path.exists() and not force:
        raise StlsynthError(f"{path} exists; pass --force to overwrite it")

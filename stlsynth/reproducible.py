"""Reproducible mode: a seeded run computes the same numbers on another x86-64 machine.

On one machine a seed gives the same history run after run, but several libraries pick their code
by the CPU they find, and training is chaotic enough to follow their rounding: with this machine's
OpenBLAS or MKL made to take another CPU's kernels, quad_landing's history changes from the first
iteration (bench/reproducible.py --emulate; the README has the figures).

Reproducible mode pins every one of these that a process can pin, before its first use:

* numba compiles for `generic` (x86-64 baseline: SSE2, no FMA; the kernels use no fastmath, so
  LLVM contracts nothing), in a kernel cache slot of its own (fast/build.py);
* torch runs its DEFAULT kernels (built for the baseline instruction set: no AVX, so no FMA) on
  one thread;
* MKL (torch's BLAS) takes its COMPATIBLE branch (Intel's conditional numerical reproducibility:
  the same results on every Intel and compatible CPU, for a fixed number of threads: one);
* OpenBLAS (numpy's and scipy's BLAS) runs its Nehalem kernels (SSE2/SSE3, no FMA; numpy 2
  needs SSE4.2 anyway) on one thread;
* numpy's own loops run their baseline build: its float64 exp, log, sin, cos, tanh, power and
  more have AVX-512 versions (X86_V4, AVX512_SPR) that a CPU with AVX-512 takes and one
  without does not, with other last bits (NPY_DISABLE_CPU_FEATURES; the AVX2 names of numpy 1.x
  too).

What a process cannot pin is glibc's libm (sin, cos, exp, log, pow, atan: the versions with FMA
where the CPU has FMA and AVX2, chosen when the program starts) and the versions of the libraries
themselves; the README says what that leaves.  The pins are environment variables read when each
library loads or first runs, so `enable` must come before any kernel is compiled, before torch's
first operation and before numpy is imported; `conflicts` says what came first.
"""

from __future__ import annotations

import ctypes
import os
import platform
import sys

from .errors import StlsynthError

ENV = "STLSYNTH_REPRODUCIBLE"
# Reproducible mode when neither --reproducible nor STLSYNTH_REPRODUCIBLE says: flipping this one
# line makes it the default (bench/reproducible.py measures what it costs).
DEFAULT = False

NUMBA_CPU = "generic"
TORCH_CAPABILITY = "DEFAULT"
OPENBLAS_CORE = {"x86_64": "Nehalem", "AMD64": "Nehalem", "aarch64": "ARMV8", "arm64": "ARMV8"}
# numpy's dispatch targets above its baseline (numpy 2: X86_V3 ...; numpy 1.x: AVX2 ...); a name
# this numpy does not dispatch on is ignored
NUMPY_DISABLED = ("X86_V3", "X86_V4", "AVX512_ICL", "AVX512_SPR", "AVX", "AVX2", "FMA3", "F16C", "AVX512F",
                  "AVX512CD", "AVX512_KNL", "AVX512_KNM", "AVX512_SKX", "AVX512_CLX", "AVX512_CNL", "AVX512FP16")

_TRUE, _FALSE = ("1", "true", "yes", "on"), ("0", "false", "no", "off")


class NotReproducible(StlsynthError):
    """Reproducible mode was asked for in a process that already runs native CPU code."""


def pins() -> dict[str, str]:
    """The environment reproducible mode sets (each library reads its variable when it loads)."""
    env = {"NUMBA_CPU_NAME": NUMBA_CPU, "NUMBA_CPU_FEATURES": "",
           "ATEN_CPU_CAPABILITY": TORCH_CAPABILITY.lower(),
           "MKL_CBWR": "COMPATIBLE", "MKL_DYNAMIC": "FALSE", "OMP_DYNAMIC": "FALSE",
           "OPENBLAS_NUM_THREADS": "1", "NPY_DISABLE_CPU_FEATURES": " ".join(NUMPY_DISABLED)}
    core = OPENBLAS_CORE.get(platform.machine())
    if core is not None:
        env["OPENBLAS_CORETYPE"] = core
    return env


def requested(flag: bool | None = None) -> bool:
    """Whether a command runs in reproducible mode: its --reproducible/--native flag, else
    STLSYNTH_REPRODUCIBLE (1/true/yes/on or 0/false/no/off), else DEFAULT."""
    if flag is not None:
        return flag
    value = os.environ.get(ENV)
    if value is None or not value.strip():
        return DEFAULT
    v = value.strip().lower()
    if v in _TRUE:
        return True
    if v in _FALSE:
        return False
    raise StlsynthError(f"{ENV} must be 1 or 0 (true/false, yes/no, on/off), got `{value}`")


def active() -> bool:
    """Whether this process runs in reproducible mode (`enable` was called here or in a parent)."""
    return all(os.environ.get(k) == v for k, v in pins().items())


def enable() -> dict[str, str]:
    """Pin this process (and the processes it starts) to the portable code paths; returns
    `targets()`.  Raises NotReproducible where a library already runs native code."""
    _refuse(_loaded_conflicts())  # before anything changes: a refused call leaves the process as it was
    os.environ.update(pins())
    numba = sys.modules.get("numba")
    if numba is not None and _numba_codegen() is None:
        numba.core.config.reload_config()  # numba reads its variables on import: read them again
    import torch
    torch.set_num_threads(1)
    _refuse(conflicts())
    return targets()


def _refuse(problems: list[str]) -> None:
    if problems:
        raise NotReproducible("reproducible mode must be set before native code runs in this process ("
                              + "; ".join(problems) + f"): set {ENV}=1 before starting Python")


def _loaded_conflicts() -> list[str]:
    """The conflicts that can be seen without fixing a library's choice (numba, OpenBLAS)."""
    out = []
    numba = _numba_target()
    if numba not in (f"{NUMBA_CPU} (no features)", "not started"):
        out.append(f"numba already compiles for {numba}")
    core = OPENBLAS_CORE.get(platform.machine())
    if core is not None:
        out += [f"OpenBLAS ({lib}) already runs its {name} kernels"
                for lib, name in _openblas_cores().items() if name.lower() != core.lower()]
    numpy = _numpy_code()
    if numpy not in ("baseline", "not loaded"):
        out.append(f"numpy already runs its {numpy} loops")
    return out


def conflicts() -> list[str]:
    """What in this process runs other code than reproducible mode's (empty: none).  Asking
    torch and MKL fixes their choice (from the environment as it is now)."""
    out = _loaded_conflicts()
    t = targets()
    if "torch" in sys.modules and t["torch"] != TORCH_CAPABILITY:
        out.append(f"torch already runs its {t['torch']} kernels")
    if t["mkl"] not in ("COMPATIBLE", "not loaded", "unknown"):
        out.append(f"MKL already runs its {t['mkl']} branch")
    return out


def targets() -> dict[str, str]:
    """The CPU code paths this process uses (report.json records them)."""
    out = {"numba": _numba_target()}
    torch = sys.modules.get("torch")
    out["torch"] = torch.backends.cpu.get_cpu_capability() if torch is not None else "not loaded"
    out["mkl"] = _mkl_branch() if torch is not None else "not loaded"
    out["numpy"] = _numpy_code()
    cores = _openblas_cores()
    out["openblas"] = ", ".join(sorted(set(cores.values()))) if cores else "not loaded"
    return out


def _numba_codegen():
    """numba's JIT code generator, or None before it exists (it is made, with its CPU target,
    when the first function is decorated)."""
    numba = sys.modules.get("numba")
    if numba is None:
        return None
    from numba.core.registry import cpu_target
    if "_toplevel_target_context" not in vars(cpu_target):
        return None
    return cpu_target.target_context.codegen()


def _numba_target() -> str:
    codegen = _numba_codegen()
    if codegen is None:
        return "not started"
    _, cpu, features = codegen.magic_tuple()
    if features == "":
        return f"{cpu} (no features)"
    return f"{cpu} (host features)" if "+" in features else f"{cpu} ({features})"


def _numpy_code() -> str:
    """numpy's dispatch targets in use that reproducible mode turns off ("baseline": none; read
    from numpy, so only once it is loaded)."""
    if "numpy" not in sys.modules:
        return "not loaded"
    try:
        from numpy._core import _multiarray_umath as umath
    except ImportError:  # numpy 1.x
        from numpy.core import _multiarray_umath as umath  # type: ignore[no-redef]
    on = [t for t in getattr(umath, "__cpu_dispatch__", []) if t in NUMPY_DISABLED and umath.__cpu_features__.get(t)]
    return " ".join(on) if on else "baseline"


def _mkl_branch() -> str:
    """The code branch of torch's MKL (Intel's CNR setting): read from MKL_CBWR on MKL's first
    call, so this names the branch MKL has or, before its first call, the one it will take."""
    import torch
    try:
        lib = ctypes.CDLL(os.path.join(os.path.dirname(torch.__file__), "lib", "libtorch_cpu.so"))
        get = lib.mkl_serv_cbwr_get  # MKL's internal name of mkl_cbwr_get (statically linked)
    except (OSError, AttributeError):
        return "unknown"
    get.restype, get.argtypes = ctypes.c_int, [ctypes.c_int]
    branch = get(1)  # MKL_CBWR_BRANCH
    return {3: "COMPATIBLE"}.get(branch, "native" if branch in (1, 2) else f"branch {branch}")


def _openblas_cores() -> dict[str, str]:
    """{library file: OpenBLAS core name} of the OpenBLAS builds loaded in this process (Linux)."""
    try:
        with open("/proc/self/maps") as f:
            paths = sorted({line.split()[-1] for line in f if "openblas" in line.rsplit("/", 1)[-1].lower()})
    except OSError:
        return {}
    out = {}
    for path in paths:
        try:
            lib = ctypes.CDLL(path)
        except OSError:
            continue
        for name in ("scipy_openblas_get_corename64_", "scipy_openblas_get_corename", "openblas_get_corename"):
            fn = getattr(lib, name, None)
            if fn is not None:
                fn.restype = ctypes.c_char_p
                out[os.path.basename(path)] = (fn() or b"?").decode(errors="replace")
                break
    return out

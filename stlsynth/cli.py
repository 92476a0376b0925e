"""The `stlsynth` command line: check, monitor (and, as they land, simulate, train, verify, export).

Each command is a thin shell over library calls.  User errors are `StlsynthError`s, printed as one
located line (plus the offending source line) with exit code 1; no traceback reaches the user.
Heavy imports (torch) happen inside the commands that need them, so `check` stays fast.
"""

from __future__ import annotations

import functools
import math
import os
import sys
from pathlib import Path
from typing import Optional

import typer

from . import __version__, jsonout
from .errors import StlsynthError
from .files import os_error

app = typer.Typer(add_completion=False, no_args_is_help=True, pretty_exceptions_enable=False,
                  help="Synthesize neural-network feedback controllers for DT-STL tasks.")


BACKEND_HELP = "local | ray: where the parallel work runs (ray: pip install 'stlsynth\\[ray]')."
ADDRESS_HELP = "The Ray cluster for --backend ray (default: RAY_ADDRESS, else a Ray instance started for this call)."


def _fail(message: str) -> None:
    print(message, file=sys.stderr)
    raise typer.Exit(1)


INTERNAL_ERROR = 70  # EX_SOFTWARE: a bug in stlsynth, never the user's input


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


def _version(value: bool) -> None:
    if value:
        print(f"stlsynth {__version__}")
        raise typer.Exit()


@app.callback()
def _main(version: bool = typer.Option(False, "--version", callback=_version, is_eager=True,
                                       help="Print the version and exit.")) -> None:
    pass


# --------------------------------------------------------------------------- check

@app.command()
@user_errors
def check(spec: Path = typer.Argument(..., help="The .stl spec file."),
          signals: Optional[str] = typer.Option(None, help="Comma-separated signal names; "
                                                "any other free name is then an error."),
          param: Optional[list[str]] = typer.Option(None, "--param", help="Override a param: NAME=VALUE."),
          as_json: bool = typer.Option(False, "--json", help="Print one JSON object.")) -> None:
    """Parse and validate a spec; print its definitions, positive normal form, horizon, predicates."""
    from .spec import load_spec
    from .spec.printer import formula as ftext, number
    from .spec.rewrite import evaluation_form, predicates

    sig = [s.strip() for s in signals.split(",") if s.strip()] if signals else None
    s = load_spec(spec, parse_params(param), sig)
    nnf = evaluation_form(s.formula)
    preds = [{"id": i, "text": ftext(p, digits=12), "line": p.span.line if p.span else None}
             for i, p in enumerate(predicates(nnf))]
    defs = []
    for d in s.definitions:
        text = (number(d.value) if d.kind == "param" else
                "" if d.kind == "signal" else
                "[" + ", ".join(number(v) for v in d.value) + "]" if d.kind == "table" else
                f"({', '.join(d.value[0])}) = {d.value[1]}" if d.kind == "family" else
                ftext(d.value, digits=12) if d.kind == "formula" else _expr_text(d.value))
        defs.append({"name": d.name, "kind": d.kind, "line": d.line, "text": text})
    warnings = [w.render(str(spec)) for w in s.warnings]
    if as_json:
        print(jsonout.dumps({"file": str(spec), "params": s.params, "definitions": defs,
                          "formula": ftext(s.formula), "nnf": ftext(nnf), "horizon": s.horizon,
                          "signals": s.signals, "predicates": preds, "warnings": warnings,
                          "compact": s.compact}))
        return
    for w in warnings:
        print(w, file=sys.stderr)
    from rich.console import Console
    from rich.markup import escape
    from rich.table import Table
    con = Console(highlight=False)
    con.print(f"[bold]{escape(str(spec))}[/bold]: ok")
    if defs:
        t = Table("name", "kind", "line", "definition", box=None, pad_edge=False)
        for d in defs:
            t.add_row(escape(d["name"]), d["kind"], str(d["line"]), escape(d["text"]))
        con.print(t)
    if s.compact is not None:
        con.print(f"[bold]formula (as written):[/bold] {escape(s.compact)}", soft_wrap=True)
        con.print(f"[bold]expanded:[/bold] {len(preds)} predicates")
    con.print(f"[bold]formula (positive normal form):[/bold] {escape(ftext(nnf, digits=12))}", soft_wrap=True)
    con.print(f"[bold]horizon:[/bold] {s.horizon} steps (traces need at least {s.horizon + 1})")
    con.print(f"[bold]signals:[/bold] {escape(', '.join(s.signals)) or '(none)'}")
    t = Table("id", "predicate", "line", box=None, pad_edge=False, title_justify="left",
              title="[bold]predicates[/bold]")
    for p in preds:
        t.add_row(str(p["id"]), escape(p["text"]), str(p["line"]))
    con.print(t)


def _expr_text(e) -> str:
    from .spec.printer import expr
    return expr(e, digits=12)


# ------------------------------------------------------------------------- monitor

@app.command()
@user_errors
def monitor(spec: Path = typer.Argument(..., help="The .stl spec file."),
            trace: Path = typer.Argument(..., help="A CSV trace, a directory of CSVs, or an .npz batch."),
            as_json: bool = typer.Option(False, "--json", help="Print one JSON object."),
            dtype: str = typer.Option("float64", help="float32 or float64."),
            param: Optional[list[str]] = typer.Option(None, "--param", help="Override a param: NAME=VALUE."),
            semantics: str = typer.Option("exact", help="exact, lb4tl (smooth lower bound) or "
                                          "logsumexp (stlcg soft min/max, not a bound)."),
            b: float = typer.Option(15.0, "--b", help="Sharpness of the smooth semantics."),
            show_critical: bool = typer.Option(False, "--critical",
                                               help="Explain: the predicate and step that decide it.")) -> None:
    """Robustness of traces at time 0, and whether they satisfy the spec."""
    if dtype not in ("float32", "float64"):
        raise StlsynthError(f"--dtype must be float32 or float64, got `{dtype}`")
    if semantics not in ("exact", "lb4tl", "logsumexp"):
        raise StlsynthError(f"--semantics must be exact, lb4tl or logsumexp, got `{semantics}`")
    if not b > 0:
        raise StlsynthError("--b must be positive")
    from .spec import load_spec
    from .traces import load_traces
    s = load_spec(spec, parse_params(param))
    ts = load_traces(trace, rows=s.horizon + 1)  # robustness at time 0 reads no further
    ts.require_finite(s.signals)

    import torch
    from .semantics import compile_spec, critical, robustness
    cs = compile_spec(s)
    data = torch.as_tensor(ts.data, dtype=getattr(torch, dtype))
    try:
        crit = critical(cs, data, ts.signals)
    except StlsynthError as exc:
        raise exc.located(str(trace)) from None
    exact = crit.value
    rob = exact if semantics == "exact" else robustness(cs, data, ts.signals, semantics, b)
    results = []
    for i, name in enumerate(ts.names):
        r = {"robustness": float(rob[i]), "satisfied": bool(exact[i] > 0), "horizon": cs.horizon,
             "semantics": semantics}
        if semantics != "exact":
            r["b"] = b
        if show_critical:
            pid = int(crit.pred[i])
            r["critical"] = {"time": int(crit.time[i]), "value": float(crit.value[i]),
                             "predicate": cs.predicate_text(pid), "line": cs.predicate_line(pid)}
        results.append((name, r))
    if as_json:
        if not ts.batch:
            print(jsonout.dumps(results[0][1]))
        else:
            rows = [{"trace": n, **{k: v for k, v in r.items() if k not in ("horizon", "semantics", "b")}}
                    for n, r in results]
            out = {"semantics": semantics, "horizon": cs.horizon, "results": rows,
                   "min_robustness": min(r["robustness"] for _, r in results),
                   "satisfied": sum(r["satisfied"] for _, r in results)}
            if semantics != "exact":
                out["b"] = b
            print(jsonout.dumps(out))
        return
    for name, r in results:
        prefix = f"{name}: " if ts.batch else ""
        verdict = "satisfied" if r["satisfied"] else "violated"
        also = "" if semantics == "exact" else f", exact {float(exact[results.index((name, r))]):.6g}"
        print(f"{prefix}robustness {r['robustness']:.6g} ({semantics}{also}) -> {verdict}")
        if show_critical:
            c = r["critical"]
            word = "violated" if not r["satisfied"] else "closest to violation"
            line = f"line {c['line']}, " if c["line"] else ""
            print(f"{prefix}  {word} at step {c['time']} by `{c['predicate']}` ({line}value {c['value']:.6g})")
    if ts.batch:
        n_ok = sum(r["satisfied"] for _, r in results)
        print(f"{n_ok}/{len(results)} traces satisfy the spec; "
              f"min robustness {min(r['robustness'] for _, r in results):.6g}")


# ------------------------------------------------------------------------ simulate

def torch_device(name: str):
    import torch
    if name not in ("cpu", "cuda") and not name.startswith("cuda:"):
        raise StlsynthError(f"--device must be cpu or cuda, got `{name}`")
    if name.startswith("cuda") and not torch.cuda.is_available():
        raise StlsynthError("--device cuda: CUDA is not available on this machine")
    return torch.device(name)


@app.command()
@user_errors
def simulate(target: Path = typer.Argument(..., help="A task .toml (random initial weights from --seed) "
                                           "or a trained controller .pt."),
             samples: Optional[int] = typer.Option(None, help="Simulate N uniform initial states "
                                                   "instead of the training states."),
             seed: int = typer.Option(0, help="Seed for initial weights and sampled states."),
             csv: Optional[Path] = typer.Option(None, "--csv", help="Write one CSV per trajectory here."),
             plot: Optional[Path] = typer.Option(None, "--plot", help="Write a PNG of the trajectories."),
             as_json: bool = typer.Option(False, "--json", help="Print one JSON object."),
             device: str = typer.Option("cpu", help="cpu or cuda."),
             dtype: str = typer.Option("float64", help="float32 or float64."),
             weights: Optional[Path] = typer.Option(None, "--weights", help="Controller weights JSON "
                                                    "(export format or the reference code's format)."),
             param: Optional[list[str]] = typer.Option(None, "--param", help="Override a spec param."),
             force: bool = typer.Option(False, "--force", help="Overwrite existing output files.")) -> None:
    """Roll the closed loop out and report the robustness per initial state."""
    if dtype not in ("float32", "float64"):
        raise StlsynthError(f"--dtype must be float32 or float64, got `{dtype}`")
    if samples is not None and samples < 1:
        raise StlsynthError("--samples must be >= 1")
    if plot is not None and plot.exists() and not force:
        raise StlsynthError(f"{plot} exists; pass --force to overwrite it")
    import torch
    from .dynamics import build_controller, load_weights_json, rollout
    from .semantics import critical

    ckpt = None
    if target.suffix == ".pt":
        from .train.checkpoint import load_checkpoint
        from .train.run import task_from_checkpoint
        if param:
            raise StlsynthError("--param cannot change a trained controller's task; simulate the task .toml "
                                "with --weights instead")
        ckpt = load_checkpoint(target)
        task = task_from_checkpoint(ckpt)
    else:
        from .task import load_task
        task = load_task(target, parse_params(param))
    dev = torch_device(device)
    dt = getattr(torch, dtype)
    n, m = len(task.model.states), len(task.model.actions)
    if ckpt is not None:
        from .train.run import controller_from_checkpoint
        if weights is not None:
            raise StlsynthError("--weights is for a task .toml; a checkpoint has its own weights")
        ctrl = controller_from_checkpoint(ckpt, task, dt)
    elif weights is not None:
        ctrl = load_weights_json(weights, n, m, task.steps, dtype=dt)
    else:
        ctrl = build_controller(task.config.controller, n, m, task.steps, seed, dt)
    ctrl = ctrl.to(dev)
    if samples:
        task.check_batch(samples, "the trajectories of --samples", hint="simulate fewer --samples")
        s0 = task.sample_initial(samples, seed, dt)
    else:
        s0 = task.train_states(seed, dt)
        task.check_batch(len(s0), "the trajectories of the training states",
                         hint="simulate --samples N instead")
    ini_std = task.initial_std(dt)
    gen = torch.Generator(device=dev).manual_seed(seed)
    if ini_std is not None:
        s0 = s0 + ini_std * torch.randn(s0.shape, dtype=dt, generator=torch.Generator().manual_seed(seed + 1))
    s0 = s0.to(dev)
    std = task.process_std(dt)
    with torch.no_grad():
        states, actions = rollout(task.dynamics(), ctrl, s0, task.steps,
                                  process_std=None if std is None else std.to(dev), generator=gen)
        cs = task.compiled_spec()
        crit = critical(cs, states, task.states)
    rob = crit.value.cpu()
    states_np, actions_np = states.cpu().numpy(), actions.cpu().numpy()
    if plot is not None and task.config.plot is None:
        raise StlsynthError("the task has no [plot] section (x = ..., y = ...)", file=str(task.path))
    if csv is not None:
        _write_csvs(csv, task, states_np, actions_np, force)
    if plot is not None:
        from .plot import plot_trajectories
        plot_trajectories(plot, states_np, task.states, task.spec.formula, task.config.plot.x,
                          task.config.plot.y, f"{task.path.parent.name}: {len(rob)} trajectories", rob)
    if as_json:
        print(jsonout.dumps({"robustness": [float(r) for r in rob], "min_robustness": float(rob.min()),
                          "initial_states": s0.cpu().tolist()}))
        return
    from rich.console import Console
    from rich.markup import escape
    from rich.table import Table
    con = Console(highlight=False)
    t = Table("#", "initial state", "robustness", "", "critical predicate (step)",
              title=f"{escape(str(task.path))} ({len(rob)} initial states, K = {task.steps})")
    for i in range(len(rob)):
        init = ", ".join(f"{v:.4g}" for v in s0[i].cpu().tolist())
        r = float(rob[i])
        pid = int(crit.pred[i])
        t.add_row(str(i), init, f"{r:.6g}", "[green]ok[/green]" if r > 0 else "[red]violated[/red]",
                  f"{escape(cs.predicate_text(pid))} ({int(crit.time[i])})")
    con.print(t)
    con.print(f"min robustness {float(rob.min()):.6g}; {int((rob > 0).sum())}/{len(rob)} satisfy the spec")
    if plot is not None:
        con.print(f"plot: {escape(str(plot))}")
    if csv is not None:
        con.print(f"CSV traces: {escape(str(csv))}/")


def _train_portfolio(task_file, out, restarts, workers, overrides, param, dev, engine, force,
                     max_iterations, seed, quiet, as_json, backend="local", address=None) -> None:
    import os
    from .task import load_task
    from .train.portfolio import train_portfolio
    from .train.progress import PortfolioProgress
    task = load_task(task_file, parse_params(param), overrides or None)  # validate before spawning
    for line in task.config.notices:
        print(line, file=sys.stderr)
    task.check_training(len(task.train_states(task.config.train.seed)))
    if workers is None:  # on Ray: as many at once as the cluster has cores
        workers = min(restarts, os.cpu_count() or 1) if backend == "local" else restarts
    base_seed = seed if seed is not None else task.config.train.seed
    try:
        with PortfolioProgress(restarts, max_iterations or task.config.train.max_iterations, quiet or as_json) as prog:
            report = train_portfolio(task_file, out, restarts, workers, params=parse_params(param),
                                     overrides=overrides, device=dev, engine_name=engine, force=force,
                                     max_iterations=max_iterations, seed=base_seed, on_event=prog.update,
                                     backend=backend, address=address,
                                     on_notice=lambda line: print(f"stlsynth: {line}", file=sys.stderr))
    except KeyboardInterrupt:  # the attempts checkpoint themselves, like a single run
        print(f"stlsynth: interrupted; each attempt's checkpoint is in {out / 'attempts'}/N "
              f"(continue one with --resume --out {out / 'attempts'}/N)", file=sys.stderr)
        raise typer.Exit(130)
    pf = report["portfolio"]
    if as_json:
        print(jsonout.dumps({**{k: report[k] for k in ("robustness", "iterations", "runtime_s", "controller",
                                                     "updates", "satisfied")},
                          "attempt": pf["winner"], "seed": pf["seed"], "restarts": restarts}))
    else:
        from rich.console import Console
        from rich.markup import escape
        con = Console(stderr=True, highlight=False)
        mark = "[green]satisfied[/green]" if report["satisfied"] else "[red]NOT satisfied[/red]"
        con.print(f"{mark}: attempt {pf['winner']} (seed {pf['seed']}) of {restarts}: min robustness "
                  f"{report['robustness']:.6g} after {report['iterations']} iterations; wall {pf['wall_s']:.1f} s")
        con.print(f"controller: {escape(str(report['controller']))}\nattempts:   {escape(str(out))}/attempts/")
    if not report["satisfied"]:
        raise typer.Exit(2)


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


@app.command()
@user_errors
def train(task_file: Path = typer.Argument(..., metavar="TASK.toml", help="The task to train."),
          out: Optional[Path] = typer.Option(None, "--out", help="Output folder (default: runs/<task folder name>)."),
          seed: Optional[int] = typer.Option(None, help="Seed (initial weights and all sampling); overrides train.seed."),
          algorithm: Optional[str] = typer.Option(None, help="dropout (Algorithm 1) | standard (Algorithm 2)."),
          max_iterations: Optional[int] = typer.Option(None, "--max-iterations", help="Iteration cap."),
          device: str = typer.Option("cpu", help="cpu | cuda"),
          engine: str = typer.Option("auto", help="auto (compiled numba kernels on CPU, else torch) | numba | torch."),
          resume: bool = typer.Option(False, "--resume", help="Continue the run in --out from its checkpoint."),
          force: bool = typer.Option(False, "--force", help="Overwrite an existing run in --out."),
          faithful: bool = typer.Option(False, "--faithful", help="The paper's Algorithm 1 as published (lr 1e-3, "
                                        "unguarded re-smoothing, no restarts): to rerun its tables."),
          quiet: bool = typer.Option(False, "--quiet", help="No progress bar; a plain log line every 50 iterations."),
          as_json: bool = typer.Option(False, "--json", help="Print the summary as JSON."),
          restarts: int = typer.Option(1, "--restarts", help="Independent attempts (seeds S, S+1, ...) in parallel; "
                                       "the first to satisfy the spec stops the others."),
          workers: Optional[int] = typer.Option(None, "--workers", help="Worker processes for --restarts "
                                                "(default: min(restarts, CPU cores))."),
          set_: Optional[list[str]] = typer.Option(None, "--set", help="Override a task key, e.g. train.N1=60."),
          param: Optional[list[str]] = typer.Option(None, "--param", help="Override a spec param, e.g. K=500."),
          backend: str = typer.Option("local", "--backend", help="Where --restarts' attempts run: " + BACKEND_HELP),
          address: Optional[str] = typer.Option(None, "--address", help=ADDRESS_HELP)) -> None:
    """Train a controller for a task (Algorithm 1 by default) and write checkpoint and reports."""
    from .backends import check_backend
    check_backend(backend, address)
    if backend != "local" and restarts < 2:
        raise StlsynthError("--backend ray runs the attempts of --restarts R (R >= 2); a single run trains here")
    overrides = parse_sets(set_)
    if seed is not None:
        overrides.setdefault("train", {})["seed"] = seed
    if faithful:
        overrides.setdefault("train", {})["faithful"] = True
    if algorithm is not None:
        if algorithm not in ("dropout", "standard"):
            raise StlsynthError(f"--algorithm must be dropout or standard, got `{algorithm}`")
        overrides.setdefault("train", {})["algorithm"] = algorithm
    if max_iterations is not None and max_iterations < 1:
        raise StlsynthError("--max-iterations must be >= 1")
    if resume and (overrides or param):
        raise StlsynthError("--resume continues the run as it was; only --max-iterations may change")
    dev = str(torch_device(device))
    out = out if out is not None else Path("runs") / task_file.resolve().parent.name
    if restarts < 1:
        raise StlsynthError("--restarts must be >= 1")
    if restarts > 1:
        if resume:
            raise StlsynthError("--resume continues a single run; resume one of DIR/attempts/N instead")
        _train_portfolio(task_file, out, restarts, workers, overrides, param, dev, engine, force,
                         max_iterations, seed, quiet, as_json, backend, address)
        return
    from .train.run import Interrupted, train as run_train
    from .train.progress import Progress
    progress = Progress(quiet=quiet or as_json)
    try:
        with progress:
            summary = run_train(task_file, out, params=parse_params(param), overrides=overrides,
                                device=dev, engine_name=engine, resume=resume, force=force, max_iterations=max_iterations,
                                on_start=progress.start, on_record=progress.update)
    except Interrupted as exc:
        print(f"stlsynth: interrupted; checkpoint saved to {exc.summary['controller']} "
              f"(continue with --resume)", file=sys.stderr)
        raise typer.Exit(130)
    if as_json:
        print(jsonout.dumps({k: summary[k] for k in ("robustness", "iterations", "runtime_s", "controller",
                                                  "updates", "satisfied")}))
    else:
        progress.summary(summary, out)
    if not summary["satisfied"]:
        raise typer.Exit(2)


@app.command()
@user_errors
def verify(controller: Path = typer.Argument(..., metavar="CONTROLLER.pt", help="A checkpoint from `stlsynth train`."),
           samples: int = typer.Option(100_000, "--samples", help="M, the number of i.i.d. initial states."),
           coverage: float = typer.Option(0.9998, help="delta1 of the guarantee Pr\\[Pr\\[satisfy] >= delta1] >= delta2."),
           level: Optional[int] = typer.Option(None, "--level", help="The order statistic l (default ceil((M+1)(1-1e-4)))."),
           seed: int = typer.Option(0, help="Seed of the initial states and noise."),
           noise: Optional[bool] = typer.Option(None, "--noise/--no-noise", help="Simulate the task's noise (default: if it has any)."),
           batch_size: int = typer.Option(2000, "--batch-size", help="Runs simulated at once (bounds memory)."),
           device: str = typer.Option("cpu", help="cpu | cuda"),
           engine: str = typer.Option("auto", help="auto | numba | torch"),
           out: Optional[Path] = typer.Option(None, "--out", help="Folder for verify.json/.md and robustness_hist.png "
                                              "(default: the checkpoint's folder)."),
           force: bool = typer.Option(False, "--force", help="Overwrite existing verification files."),
           as_json: bool = typer.Option(False, "--json", help="Print the result as JSON."),
           backend: str = typer.Option("local", "--backend", help=BACKEND_HELP),
           address: Optional[str] = typer.Option(None, "--address", help=ADDRESS_HELP)) -> None:
    """Statistical verification: simulate M random initial states and bound the satisfaction probability."""
    from .backends import check_backend
    check_backend(backend, address)
    if samples < 1:
        raise StlsynthError("--samples must be >= 1")
    if batch_size < 1:
        raise StlsynthError("--batch-size must be >= 1")
    if not 0 < coverage < 1:
        raise StlsynthError("--coverage must be in (0, 1)")
    if level is not None and not 1 <= level <= samples:
        raise StlsynthError(f"--level must be in 1..{samples}")
    out = out if out is not None else controller.parent
    files = [out / "verify.json", out / "verify.md", out / "robustness_hist.png"]
    if not force and any(f.exists() for f in files):
        raise StlsynthError(f"{next(f for f in files if f.exists())} exists; pass --force to overwrite it")
    from .atomic import write_error
    try:  # before the runs: a folder that cannot be written fails fast
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise write_error(out, exc) from None
    import torch
    from .train.checkpoint import load_checkpoint
    from .train.run import controller_from_checkpoint, make_engine, task_from_checkpoint
    from .verify import markdown, plot_histogram, verify as run_verify
    data = load_checkpoint(controller)
    task = task_from_checkpoint(data)
    dev = str(torch_device(device))
    ctrl = controller_from_checkpoint(data, task, torch.float64)
    eng = make_engine(task, ctrl, torch.float64, dev, engine)
    theta = data["theta"].to(torch.float64)
    from rich.console import Console
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TimeElapsedColumn, TimeRemainingColumn
    con = Console(stderr=True, highlight=False)
    bar = Progress("verify", BarColumn(), MofNCompleteColumn(), TimeElapsedColumn(), TimeRemainingColumn(),
                   console=con, disable=as_json)
    from .backends import distributed
    from .verify import Source
    with bar, distributed(backend, address) as ex:
        job = bar.add_task("runs", total=samples)
        res = run_verify(task, eng, theta, samples=samples, coverage=coverage, ell=level, seed=seed,
                         noise=noise, batch_size=batch_size,
                         progress=lambda done, total: bar.update(job, completed=done), executor=ex,
                         source=None if ex is None else Source(data, engine, dev),
                         on_retry=lambda line: con.print(f"stlsynth: {line}", markup=False))
    from .atomic import atomic_text
    atomic_text(out / "verify.json", jsonout.dumps(res.to_json(), indent=2) + "\n")
    atomic_text(out / "verify.md", markdown(res, str(controller)))
    plot_histogram(out / "robustness_hist.png", res)
    if as_json:
        print(jsonout.dumps(res.to_json()))
    else:
        from rich.markup import escape
        from rich.table import Table
        pr = Console(highlight=False)
        t = Table("coverage delta1", "confidence delta2", title=f"l = {res.ell} of M = {res.samples}, R_(l) = {res.R_ell:.6g}")
        for c, d in res.table:
            t.add_row(f"{c:g}", f"{d:.4g}")
        pr.print(t)
        if res.guarantee_holds:
            pr.print(f"[green]guarantee holds[/green]: Pr\\[ Pr\\[satisfy] >= {res.coverage:g} ] >= {res.confidence:.4g}")
        else:
            pr.print(f"[red]guarantee does not hold[/red]: R_(l) = {res.R_ell:.6g} >= 0")
        pr.print(f"empirical satisfaction {100 * res.empirical_satisfaction:.3f} % of {res.samples} runs"
                 f"{' (with noise)' if res.noise else ''}; min robustness {res.min_robustness:.6g}")
        init = ", ".join(f"{k} = {v:.6g}" for k, v in res.worst_initial_state.items())
        cr = res.worst_critical
        where = "" if cr["line"] is None else f" (line {cr['line']})"
        pr.print(f"worst run #{res.worst_index} from ({escape(init)}): `{escape(cr['predicate'])}` "
                 f"at step {cr['time']}{where}")
        o = escape(str(out))
        pr.print(f"reports: {o}/verify.md, {o}/verify.json, {o}/robustness_hist.png ({res.runtime_s:.1f} s)")
    if not res.guarantee_holds:
        raise typer.Exit(2)


@app.command("export")
@user_errors
def export_cmd(controller: Path = typer.Argument(..., metavar="CONTROLLER.pt", help="A checkpoint from `stlsynth train`."),
               fmt: str = typer.Option(..., "--format", help="onnx | torchscript | json"),
               out: Path = typer.Option(..., "--out", help="The file to write."),
               dtype: str = typer.Option("float32", help="float32 | float64 (onnx, torchscript)."),
               include_inputs: bool = typer.Option(False, "--include-inputs",
                                                   help="Also output the model's derived \\[inputs] (saturations)."),
               force: bool = typer.Option(False, "--force", help="Overwrite FILE.")) -> None:
    """Export the trained controller for deployment or verification tools."""
    if out.exists() and not force:
        raise StlsynthError(f"{out} exists; pass --force to overwrite it")
    if dtype not in ("float32", "float64"):
        raise StlsynthError(f"--dtype must be float32 or float64, got `{dtype}`")
    import torch
    from .export import FORMATS, export
    if fmt not in FORMATS:
        raise StlsynthError(f"--format must be one of {', '.join(FORMATS)}, got `{fmt}`")
    from .train.checkpoint import load_checkpoint
    from .train.run import controller_from_checkpoint, task_from_checkpoint
    data = load_checkpoint(controller)
    task = task_from_checkpoint(data)
    ctrl = controller_from_checkpoint(data, task, torch.float64)
    export(ctrl, task, fmt, out, getattr(torch, dtype), include_inputs)
    print(f"wrote {out} ({fmt}: inputs state [batch, {len(task.states)}] = ({', '.join(task.states)}) and "
          f"step k [batch, 1]; outputs action [batch, {len(task.model.actions)}]"
          f"{' and plant_input' if include_inputs and fmt != 'json' else ''})", file=sys.stderr)


def _write_csvs(folder: Path, task, states, actions, force: bool) -> None:
    """One CSV per trajectory; every target is checked before any is written, each written atomically."""
    from .atomic import atomic_text, write_error
    paths = [folder / f"trajectory_{b:04d}.csv" for b in range(states.shape[0])]
    if not force:
        for path in paths:
            if path.exists():
                raise StlsynthError(f"{path} exists; pass --force to overwrite it")
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise write_error(folder, exc) from None
    header = ["k", *task.states, *task.model.actions]
    for b, path in enumerate(paths):
        rows = [",".join(header)]
        for k in range(states.shape[1]):
            acts = [repr(float(a)) for a in actions[b, k]] if k < actions.shape[1] else [""] * actions.shape[2]
            rows.append(",".join([str(k), *(repr(float(v)) for v in states[b, k]), *acts]))
        atomic_text(path, "\n".join(rows) + "\n")


from .sweep import register as _register_sweep  # noqa: E402  (the command needs the helpers above)

_register_sweep(app)


def main() -> None:
    try:
        app()
    except Exception as exc:  # raised outside a command (argument conversion, click itself)
        try:
            internal_error(exc)
        except typer.Exit as stop:
            sys.exit(stop.exit_code)


if __name__ == "__main__":
    main()

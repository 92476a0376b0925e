"""`stlsynth monitor SPEC TRACE`: robustness of recorded traces at time 0."""

from __future__ import annotations

from pathlib import Path

import typer

from .. import jsonout
from ..errors import StlsynthError
from .base import DType, Semantics, app, choice, parse_params, user_errors


@app.command()
@user_errors
def monitor(spec: Path = typer.Argument(..., help="The .stl spec file."),
            trace: Path = typer.Argument(..., help="A CSV trace, a directory of CSVs, or an .npz batch."),
            as_json: bool = typer.Option(False, "--json", help="Print one JSON object."),
            dtype: DType = choice(DType, DType.float64, "--dtype", "float32 or float64."),
            param: list[str] | None = typer.Option(None, "--param", help="Override a param: NAME=VALUE."),
            semantics: Semantics = choice(Semantics, Semantics.exact, "--semantics",
                                          "exact, lb4tl (smooth lower bound) or logsumexp (stlcg soft "
                                          "min/max, not a bound)."),
            b: float = typer.Option(15.0, "--b", help="Sharpness of the smooth semantics."),
            show_critical: bool = typer.Option(False, "--critical",
                                               help="Explain: the predicate and step that decide it.")) -> None:
    """Robustness of traces at time 0, and whether they satisfy the spec."""
    if not b > 0:
        raise StlsynthError("--b must be positive")
    from ..spec import load_spec
    from ..traces import load_traces
    s = load_spec(spec, parse_params(param))
    ts = load_traces(trace, rows=s.horizon + 1)  # robustness at time 0 reads no further
    ts.require_finite(s.signals)

    import torch

    from ..semantics import compile_spec, critical, robustness
    cs = compile_spec(s)
    data = torch.as_tensor(ts.data, dtype=dtype.torch)
    try:
        crit = critical(cs, data, ts.signals)
    except StlsynthError as exc:
        raise exc.located(str(trace)) from None
    exact = crit.value
    sem = semantics.value
    rob = exact if sem == "exact" else robustness(cs, data, ts.signals, sem, b)
    results = []
    for i, name in enumerate(ts.names):
        r = {"robustness": float(rob[i]), "satisfied": bool(exact[i] > 0), "horizon": cs.horizon,
             "semantics": sem}
        if sem != "exact":
            r["b"] = b
        if show_critical:
            pid = int(crit.pred[i])
            r["critical"] = {"time": int(crit.time[i]), "value": float(crit.value[i]),
                             "predicate": cs.predicate_text(pid), "line": cs.predicate_line(pid)}
        results.append((name, r))
    if as_json:
        print(jsonout.dumps(_json(results, ts.batch, sem, cs.horizon, b)))
    else:
        _print(results, [float(e) for e in exact], ts.batch, sem, show_critical)


def _json(results: list, batch: bool, sem: str, horizon: int, b: float) -> dict:
    if not batch:
        return results[0][1]
    rows = [{"trace": n, **{k: v for k, v in r.items() if k not in ("horizon", "semantics", "b")}}
            for n, r in results]
    out = {"semantics": sem, "horizon": horizon, "results": rows,
           "min_robustness": min(r["robustness"] for _, r in results),
           "satisfied": sum(r["satisfied"] for _, r in results)}
    if sem != "exact":
        out["b"] = b
    return out


def _print(results: list, exact: list[float], batch: bool, sem: str, show_critical: bool) -> None:
    for (name, r), ex in zip(results, exact, strict=True):
        prefix = f"{name}: " if batch else ""
        verdict = "satisfied" if r["satisfied"] else "violated"
        also = "" if sem == "exact" else f", exact {ex:.6g}"
        print(f"{prefix}robustness {r['robustness']:.6g} ({sem}{also}) -> {verdict}")
        if show_critical:
            c = r["critical"]
            word = "violated" if not r["satisfied"] else "closest to violation"
            line = f"line {c['line']}, " if c["line"] else ""
            print(f"{prefix}  {word} at step {c['time']} by `{c['predicate']}` ({line}value {c['value']:.6g})")
    if batch:
        n_ok = sum(r["satisfied"] for _, r in results)
        print(f"{n_ok}/{len(results)} traces satisfy the spec; "
              f"min robustness {min(r['robustness'] for _, r in results):.6g}")

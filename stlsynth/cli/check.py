"""`stlsynth check SPEC`: parse and validate a spec, print what it means."""

from __future__ import annotations

import sys
from pathlib import Path

import typer

from .. import jsonout
from .base import app, parse_params, user_errors


@app.command()
@user_errors
def check(spec: Path = typer.Argument(..., help="The .stl spec file."),
          signals: str | None = typer.Option(None, help="Comma-separated signal names; "
                                                "any other free name is then an error."),
          param: list[str] | None = typer.Option(None, "--param", help="Override a param: NAME=VALUE."),
          as_json: bool = typer.Option(False, "--json", help="Print one JSON object.")) -> None:
    """Parse and validate a spec; print its definitions, positive normal form, horizon, predicates."""
    from ..spec import load_spec
    from ..spec.printer import formula as ftext
    from ..spec.rewrite import evaluation_form, predicates

    sig = [s.strip() for s in signals.split(",") if s.strip()] if signals else None
    s = load_spec(spec, parse_params(param), sig)
    nnf = evaluation_form(s.formula)
    preds = [{"id": i, "text": ftext(p, digits=12), "line": p.span.line if p.span else None}
             for i, p in enumerate(predicates(nnf))]
    defs = [{"name": d.name, "kind": d.kind, "line": d.line, "text": _definition_text(d)} for d in s.definitions]
    warnings = [w.render(str(spec)) for w in s.warnings]
    if as_json:
        print(jsonout.dumps({"file": str(spec), "params": s.params, "definitions": defs,
                             "formula": ftext(s.formula), "nnf": ftext(nnf), "horizon": s.horizon,
                             "signals": s.signals, "predicates": preds, "warnings": warnings,
                             "compact": s.compact}))
        return
    for w in warnings:
        print(w, file=sys.stderr)
    _print(spec, s, ftext(nnf, digits=12), defs, preds)


def _definition_text(d) -> str:
    from ..spec.printer import expr, formula, number
    if d.kind == "param":
        return number(d.value)
    if d.kind == "signal":
        return ""
    if d.kind == "table":
        return "[" + ", ".join(number(v) for v in d.value) + "]"
    if d.kind == "family":
        return f"({', '.join(d.value[0])}) = {d.value[1]}"
    return formula(d.value, digits=12) if d.kind == "formula" else expr(d.value, digits=12)


def _print(spec: Path, s, nnf: str, defs: list[dict], preds: list[dict]) -> None:
    """The human-readable answer; every user text is escaped (it is not rich markup)."""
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
    con.print(f"[bold]formula (positive normal form):[/bold] {escape(nnf)}", soft_wrap=True)
    con.print(f"[bold]horizon:[/bold] {s.horizon} steps (traces need at least {s.horizon + 1})")
    con.print(f"[bold]signals:[/bold] {escape(', '.join(s.signals)) or '(none)'}")
    t = Table("id", "predicate", "line", box=None, pad_edge=False, title_justify="left",
              title="[bold]predicates[/bold]")
    for p in preds:
        t.add_row(str(p["id"]), escape(p["text"]), str(p["line"]))
    con.print(t)

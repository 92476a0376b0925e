"""Repeated blocks in model files: `[agents]` and per-agent entries `"x[i]"`, expanded to flat names.

A model declares `[agents] count = N` (agents 1..N) or `range = [first, last]`; its states,
actions, inputs and equations may then be written once as `"x[i]"`, and `[parameters]` may hold
tables (`gx = [...]`, read as `gx[i]`, numbered from 1 as in the spec language).  Expansion works
on the TOML data before validation, so everything downstream (the torch step, the compiled
kernels, traces, exports) sees exactly the flat model a written-out file gives: `x[i]` becomes
`x<k>`, `gx[i]` the table's number, a bare `i` the agent's number.

Order (the state and action vectors' layout): a run of consecutive per-agent entries expands
agent by agent (`["x[i]", "y[i]"]` -> x1, y1, x2, y2, ...); a shared entry stays where it is.
`[inputs]` are evaluated in order, so they expand key by key (`v[i]` for every agent, then the
next key): an input may use any agent's value of an input above it.

Expressions are rewritten by a scanner over names, numbers and brackets (the expression language
has no strings); index expressions are evaluated by the spec parser as constants.  Every expanded
name passes the identifier rule and every substituted number is finite, so no user text reaches
generated code beyond what a flat file could hold.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass, field
from pathlib import Path

from .config import ModelConfig, _validate, key_line
from .errors import Span, StlsynthError
from .limits import MAX_AGENTS
from .spec.names import name_problem, show

_NAME = re.compile(r"[A-Za-z_][A-Za-z0-9_]*")
_NUMBER = re.compile(r"(\d+(\.(?!\.)\d*)?|\.\d+)([eE][+-]?\d+)?")
#: a per-agent entry or key: `NAME[VAR]`
_ENTRY = re.compile(r"([A-Za-z_][A-Za-z0-9_]*)\[\s*([A-Za-z_][A-Za-z0-9_]*)\s*\]")
_SECTIONS = ("inputs", "derivatives", "update")
_AGENT_KEYS = ("count", "range", "index")
#: `x[y[z[...]]]`: each level is rescanned, so the depth is bounded (and recursion with it)
_MAX_NESTING = 16


@dataclass(frozen=True)
class Agents:
    """A model's agents: their numbers, the index variable, and the per-agent states by base name."""

    indices: tuple[int, ...]
    index: str
    states: tuple[str, ...]  # base names of per-agent states (`x` for `x[i]`)
    #: (section, flat key) -> (key as written, agent or None, line): where an equation came from
    sources: dict = field(default_factory=dict, compare=False, repr=False)


# ---------------------------------------------------------------- locating

def _entry_line(text: str, section: str, key: str) -> int | None:
    """The line of `key` (bare or quoted) inside `[section]`, or of `section.key` inline."""
    spellings = (f'"{key}"', f"'{key}'", key)
    table = None
    for i, raw in enumerate(text.splitlines(), 1):
        line = raw.strip()
        if line.startswith("[") and line.endswith("]") and not line.startswith("[["):
            table = line.strip("[]").strip()
            continue
        if table != section:
            continue
        for q in spellings:
            if line.startswith(q) and line[len(q):].lstrip().startswith("="):
                return i
    return key_line(text, (section,))


class _Where:
    """Raise located errors in one model file."""

    def __init__(self, path: Path, text: str):
        self.path, self.text = str(path), text

    def error(self, msg: str, line: int | None, hint: str | None = None) -> StlsynthError:
        return StlsynthError(msg, file=self.path, span=Span(line, 0) if line else None, hint=hint)

    def key(self, *loc: str) -> int | None:
        return key_line(self.text, loc)


# ---------------------------------------------------------------- expansion

def _uses_indices(data: dict) -> str | None:
    """The first per-agent-looking entry of a model without [agents] (for a helpful error)."""
    for key in ("states", "actions"):
        entries = data.get(key)
        for v in entries if isinstance(entries, list) else ():
            if isinstance(v, str) and "[" in v:
                return v
    for section in _SECTIONS:
        table = data.get(section)
        if isinstance(table, dict):
            for k in table:
                if "[" in k:
                    return k
    return None


def _agent_indices(table: object, where: _Where) -> tuple[tuple[int, ...], str]:
    line = where.key("agents")
    if not isinstance(table, dict):
        raise where.error("`agents` must be a table: `[agents]` with `count = N`", line)
    unknown = [k for k in table if k not in _AGENT_KEYS]
    if unknown:
        raise where.error(f"unknown key `agents.{show(unknown[0])}` (known: count, range, index)",
                          where.key("agents", unknown[0]) or line)
    if ("count" in table) == ("range" in table):
        raise where.error("[agents] needs exactly one of `count = N` (agents 1..N) or "
                          "`range = [first, last]`", line)

    def integer(v) -> bool:
        return isinstance(v, int) and not isinstance(v, bool)
    if "count" in table:
        n, at = table["count"], where.key("agents", "count")
        if not integer(n) or n < 1:
            raise where.error(f"`agents.count` must be a positive integer, got {show(repr(n))}", at)
        MAX_AGENTS.check(n, "`agents.count`", file=where.path, span=Span(at, 0) if at else None)
        first, last = 1, n
    else:
        r, at = table["range"], where.key("agents", "range")
        if not (isinstance(r, list) and len(r) == 2 and all(integer(v) for v in r)):
            raise where.error("`agents.range` must be `[first, last]`, two integers", at)
        first, last = r
        if first < 0 or first > last:
            raise where.error(f"`agents.range` = [{first}, {last}] is empty or negative "
                              "(need 0 <= first <= last)", at)
        MAX_AGENTS.check(last - first + 1, "the number of agents in `agents.range`", file=where.path,
                         span=Span(at, 0) if at else None)
    var = table.get("index", "i")
    at = where.key("agents", "index") or line
    if not isinstance(var, str) or name_problem(var):
        raise where.error(f"`agents.index` must be a name, got {show(repr(var))}", at)
    return tuple(range(first, last + 1)), var


def _split(entry: str, var: str, where: _Where, line: int | None) -> str | None:
    """The base name of a per-agent entry `NAME[var]`, None for a plain name."""
    if "[" not in entry:
        return None
    m = _ENTRY.fullmatch(entry)
    if not m or m.group(2) != var:
        raise where.error(f"`{show(entry)}`: a per-agent entry is written `NAME[{var}]` "
                          f"({var} is the agents' index)", line)
    return m.group(1)


def _tables(params: dict, where: _Where) -> dict[str, tuple[float, ...]]:
    tables = {}
    for name, v in params.items():
        if not isinstance(v, list):
            continue
        line = _entry_line(where.text, "parameters", name)
        if name_problem(name):
            raise where.error(f"in `parameters`: {name_problem(name)}", line)
        if not v or not all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in v):
            raise where.error(f"table `parameters.{name}` must be a non-empty list of numbers", line)
        if not all(math.isfinite(x) for x in v):
            raise where.error(f"table `parameters.{name}`: every value must be a finite number", line)
        tables[name] = tuple(float(x) for x in v)
    return tables


class _Expander:
    def __init__(self, data: dict, where: _Where):
        self.where = where
        self.indices, self.var = _agent_indices(data["agents"], where)
        params = data.get("parameters") or {}
        if not isinstance(params, dict):
            raise where.error("`parameters` must be a table", where.key("parameters"))
        self.tables = _tables(params, where)
        self.params = {k: float(v) for k, v in params.items() if k not in self.tables
                       and isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)}
        self.families: dict[str, str] = {}  # base name -> "states" | "actions" | "inputs"
        self.origins: dict[str, str] = {}   # flat name -> what it came from (for clashes)
        self.sources: dict = {}
        self.integers: dict[str, int] = {}  # index text -> value

    # -- names
    def _flat(self, name: str, origin: str, line: int | None) -> str:
        problem = name_problem(name)
        if problem:
            raise self.where.error(f"{origin} expands to an invalid name: {problem}", line)
        if name in self.origins:
            raise self.where.error(f"name clash after expansion: `{name}` comes from {origin} and from "
                                   f"{self.origins[name]} (states, actions, inputs and parameters "
                                   "share one namespace)", line)
        self.origins[name] = origin
        return name

    def _family(self, base: str, kind: str, line: int | None) -> None:
        if base in self.families or base in self.tables:
            what = "a table" if base in self.tables else f"per-agent in [{self.families[base]}]"
            raise self.where.error(f"`{base}[{self.var}]`: `{base}` is already {what}", line)
        self.families[base] = kind

    def vector(self, field: str, entries: list) -> list:
        """States or actions: runs of per-agent entries expand agent by agent."""
        line = self.where.key(field)
        out: list = []
        run: list[str] = []

        def flush():
            for k in self.indices:
                out.extend(self._flat(f"{b}{k}", f"`{b}[{self.var}]` for agent {k}", line) for b in run)
            run.clear()
        for e in entries:
            base = _split(e, self.var, self.where, line) if isinstance(e, str) else None
            if base is None:
                flush()
                out.append(self._flat(e, f"`{e}` in `{field}`", line) if isinstance(e, str) else e)
            else:
                self._family(base, field, line)
                run.append(base)
        flush()
        return out

    def section(self, name: str, table: dict, agent_major: bool) -> dict:
        """An equation table; per-agent keys expand key by key, or (agent_major) a run at a time."""
        out: dict = {}
        run: list[tuple[str, str, int | None]] = []

        def flush():
            for k in self.indices:
                for base, src, line in run:
                    out[f"{base}{k}"] = self.rewrite(src, k, line, f"[{name}] {base}[{self.var}]")
                    self.sources[(name, f"{base}{k}")] = (f"{base}[{self.var}]", src, k, line)
            run.clear()
        for key, src in table.items():
            line = _entry_line(self.where.text, name, key)
            base = _split(key, self.var, self.where, line)
            if base is not None or "[" in key:
                if not isinstance(src, str):
                    raise self.where.error(f"`{name}.{key}` must be a string (an expression)", line)
            if base is None:
                flush()
                out[key] = self.rewrite(src, None, line, f"[{name}] {key}") if isinstance(src, str) else src
                self.sources[(name, key)] = (key, src, None, line)
                continue
            if name != "inputs" and self.families.get(base) != "states":
                raise self.where.error(f"[{name}] `{key}`: `{base}` is not a per-agent state",
                                       line)
            run.append((base, src, line))
            if not agent_major:
                flush()
        flush()
        return out

    def inputs(self, table: dict) -> None:
        """Register the inputs' (expanded) names, in evaluation order."""
        for key in table:
            line = _entry_line(self.where.text, "inputs", key)
            base = _split(key, self.var, self.where, line)
            if base is None:
                self._flat(key, f"input `{key}`", line)
                continue
            self._family(base, "inputs", line)
            for k in self.indices:
                self._flat(f"{base}{k}", f"`{base}[{self.var}]` for agent {k}", line)

    # -- expressions
    def rewrite(self, src: str, k: int | None, line: int | None, what: str) -> str:
        """`src` with `NAME[e]` and the bare index replaced (k: this entry's agent, None: shared)."""
        def fail(msg: str, hint: str | None = None):
            agent = f" (agent {k})" if k is not None else ""
            raise self.where.error(f"in {what} = \"{show(src, 80)}\"{agent}: {msg}", line, hint)
        if _nesting(src) > _MAX_NESTING:
            fail(f"indices nested more than {_MAX_NESTING} deep")
        out, pos, n = [], 0, len(src)
        while pos < n:
            m = _NUMBER.match(src, pos) if src[pos].isdigit() or src[pos] == "." else None
            if m and m.end() > pos:
                out.append(m.group())
                pos = m.end()
                continue
            m = _NAME.match(src, pos)
            if not m:
                out.append(src[pos])
                pos += 1
                continue
            name, pos = m.group(), m.end()
            j = pos
            while j < n and src[j] in " \t":
                j += 1
            if j < n and src[j] == "[":
                close = _matching(src, j)
                if close is None:
                    fail(f"`{name}[` has no closing `]`")
                inner = self.rewrite(src[j + 1:close], k, line, what)
                out.append(self._indexed(name, self._integer(inner, fail), fail))
                pos = close + 1
            elif name == self.var and name not in self.params:
                if k is None:
                    fail(f"the agents' index `{name}` is only defined in per-agent entries "
                         f"(`NAME[{name}]` keys)")
                out.append(str(k) if k >= 0 else f"({k})")
            elif name in self.tables:
                fail(f"`{name}` is a table: index it, e.g. `{name}[{self.var}]`")
            elif name in self.families and name not in self.origins:
                fail(f"`{name}` is per-agent: write `{name}[{self.var}]` (or `{name}[1]` for agent 1)")
            else:
                out.append(name)
        return "".join(out)

    def _integer(self, text: str, fail) -> int:
        """A constant integer index; the common `[k]` (an agent's number) is read without the parser."""
        if text.strip().isdigit() and text.strip().isascii():
            return int(text)
        if text not in self.integers:
            self.integers[text] = self._evaluate(text, fail)
        return self.integers[text]

    def _evaluate(self, text: str, fail) -> int:
        from .spec import ast as A
        from .spec.expr import constant_value, fold
        from .spec.parser import parse_expression
        try:
            e = fold(parse_expression(text, constants=self.params, names=set()))
        except StlsynthError as exc:
            fail(f"index `{show(text)}`: {exc.message}")
        if not isinstance(e, A.Num):
            fail(f"index `{show(text)}` must be a constant integer")
        v = constant_value(e)
        if not math.isfinite(v) or not float(v).is_integer() or abs(v) > 2 ** 53:
            fail(f"index `{show(text)}` = {v:g} is not an integer")
        return int(v)

    def _indexed(self, name: str, i: int, fail) -> str:
        if name in self.tables:
            table = self.tables[name]
            if not 1 <= i <= len(table):
                fail(f"index {i} is out of range: table `{name}` has {len(table)} entries, "
                     f"numbered 1 to {len(table)}")
            v = table[i - 1]
            return repr(v) if math.copysign(1.0, v) > 0 else f"({v!r})"  # -0.0 too: (-0.0)^2 is 0.0
        if name in self.families:
            if i not in self.indices:
                fail(f"`{name}[{i}]`: there is no agent {i} (agents {self.indices[0]} to {self.indices[-1]})")
            return f"{name}{i}"
        fail(f"`{name}[...]`: `{name}` is neither a table of [parameters] nor a per-agent "
             "state, action or input (unknown family)")


def _nesting(src: str) -> int:
    depth = deepest = 0
    for c in src:
        if c == "[":
            depth += 1
            deepest = max(deepest, depth)
        elif c == "]":
            depth -= 1
    return deepest


def _matching(src: str, open_at: int) -> int | None:
    depth = 0
    for j in range(open_at, len(src)):
        if src[j] == "[":
            depth += 1
        elif src[j] == "]":
            depth -= 1
            if depth == 0:
                return j
    return None


def expand(data: dict, path: Path, text: str) -> tuple[dict, Agents | None]:
    """Model TOML data with `[agents]` expanded to flat names (unchanged without `[agents]`)."""
    where = _Where(path, text)
    if "agents" not in data:
        entry = _uses_indices(data)
        if entry is not None:
            raise where.error(f"`{show(entry)}` is a per-agent entry, but the model declares no agents",
                              None, hint="add `[agents]` with `count = N`")
        return data, None
    x = _Expander(data, where)
    flat = {k: v for k, v in data.items() if k != "agents"}
    for key in ("states", "actions"):
        if isinstance(data.get(key), list):
            flat[key] = x.vector(key, data[key])
    if isinstance(data.get("parameters"), dict):
        flat["parameters"] = {k: v for k, v in data["parameters"].items() if k not in x.tables}
        for k in flat["parameters"]:
            x._flat(k, f"parameter `{k}`", _entry_line(text, "parameters", k))
    if isinstance(data.get("inputs"), dict):
        x.inputs(data["inputs"])  # all of them first: an equation may use any input
    for section in _SECTIONS:
        if isinstance(data.get(section), dict):
            flat[section] = x.section(section, data[section], agent_major=section != "inputs")
    states = tuple(b for b, kind in x.families.items() if kind == "states")
    return flat, Agents(x.indices, x.var, states, x.sources)


def model_from_data(data: dict, path: str | Path, text: str) -> tuple[ModelConfig, Agents | None]:
    """A model file's validated flat ModelConfig, and its agents (None without `[agents]`)."""
    path = Path(path)
    flat, agents = expand(data, path, text)
    model = _validate(ModelConfig, flat, path, text)
    if agents is not None:
        _check_equations(model, agents, _Where(path, text))
    return model, agents


def _check_equations(model: ModelConfig, agents: Agents, where: _Where) -> None:
    """Parse every expanded equation as the torch step will (same names, in the same order), so
    an error points at the key as written, with the agent, instead of at a name the file lacks."""
    from .spec.parser import parse_expression
    names = set(model.states) | set(model.actions)
    eqs = model.derivatives if model.derivatives is not None else model.update
    section = "derivatives" if model.derivatives is not None else "update"
    todo = [("inputs", k, v) for k, v in model.inputs.items()] + [(section, s, eqs[s]) for s in model.states]
    for sec, key, src in todo:
        try:
            parse_expression(src, constants=model.parameters, names=names)
        except StlsynthError as exc:
            written, original, k, line = agents.sources[(sec, key)]
            agent = f" (agent {k}: `{show(src, 80)}`)" if k is not None else ""
            raise where.error(f"in [{sec}] {written} = \"{show(original, 80)}\"{agent}: {exc.message}",
                              line, exc.hint) from None
        if sec == "inputs":
            names.add(key)


# ---------------------------------------------------------------- task files

def _per_agent_point(point: dict, agents: Agents | None, where: _Where, loc: tuple[str, ...]) -> dict:
    """`{"x[i]": v}` -> `{x1: v1, x2: v2, ...}` (v one number for every agent, or a list of one each)."""
    line = where.key(*loc)
    what = ".".join(loc)
    out: dict = {}
    origin: dict = {}

    def put(name: str, value, src: str) -> None:
        if name in out:
            raise where.error(f"`{what}`: name clash after expansion: {src} gives `{name}`, which "
                              f"{origin[name]} gives too", line)
        out[name], origin[name] = value, src
    for key, value in point.items():
        m = _ENTRY.fullmatch(key)
        if m is None:
            put(key, value, f"`{key}`")
            continue
        base, var = m.groups()
        if agents is None:
            raise where.error(f"`{what}`: `{key}` is a per-agent key, but the model declares no agents", line)
        if var != agents.index:
            raise where.error(f"`{what}`: `{key}`: the model's agents are indexed by `{agents.index}`, "
                              f"write `{base}[{agents.index}]`", line)
        if base not in agents.states:
            known = ", ".join(f"{b}[{var}]" for b in agents.states) or "none"
            raise where.error(f"`{what}`: `{key}`: `{base}` is not a per-agent state of the model "
                              f"(per-agent states: {known})", line)
        values = value if isinstance(value, list) else [value] * len(agents.indices)
        if len(values) != len(agents.indices):
            raise where.error(f"`{what}`: `{key}` has {len(values)} values but the model has "
                              f"{len(agents.indices)} agents (give one number, or one per agent)", line)
        for k, v in zip(agents.indices, values, strict=True):
            put(f"{base}{k}", v, f"`{key}` for agent {k}")
    return out


def expand_task(cfg, agents: Agents | None, path: str | Path, text: str):
    """A TaskConfig with per-agent keys of [initial] low/high, [noise] and [controller]
    input_center/input_scale expanded (else `cfg` itself)."""
    from pydantic import ValidationError
    points = [("initial", "low"), ("initial", "high"), ("controller", "input_center"), ("controller", "input_scale")]
    if cfg.noise is not None:
        points += [("noise", "process"), ("noise", "initial")]
    if not any(_ENTRY.fullmatch(k) for t, f in points for k in getattr(getattr(cfg, t), f)):
        return cfg
    where = _Where(Path(path), text)
    update: dict = {}
    for table in ("initial", "noise", "controller"):
        obj = getattr(cfg, table)
        if obj is None:
            continue
        fields = {f: _per_agent_point(getattr(obj, f), agents, where, (table, f))
                  for t, f in points if t == table}
        try:
            update[table] = type(obj).model_validate({**obj.model_dump(), **fields})
        except ValidationError as exc:
            msg = exc.errors()[0]["msg"].removeprefix("Value error, ")
            raise where.error(msg, where.key(table)) from None
    return cfg.model_copy(update=update)


# ---------------------------------------------------------------- written out

def flat_toml(model: ModelConfig) -> str:
    """The model as a flat model file (what `[agents]` expands to): loading it gives `model` again."""
    import json

    def s(v: str) -> str:
        return json.dumps(v)

    def num(v: float) -> str:
        return repr(float(v))
    lines = [f"name = {s(model.name)}", f"dt = {num(model.dt)}", "",
             f"states = [{', '.join(map(s, model.states))}]",
             f"actions = [{', '.join(map(s, model.actions))}]"]
    if model.inputs:
        lines += ["", "[inputs]"] + [f"{k} = {s(v)}" for k, v in model.inputs.items()]
    section = "derivatives" if model.derivatives is not None else "update"
    eqs = model.derivatives if model.derivatives is not None else model.update
    lines += ["", f"[{section}]"] + [f"{k} = {s(v)}" for k, v in eqs.items()]
    lines += ["", "[integrator]", f"method = {s(model.integrator.method)}",
              f"substeps = {model.integrator.substeps}"]
    if model.parameters:
        lines += ["", "[parameters]"] + [f"{k} = {num(v)}" for k, v in model.parameters.items()]
    return "\n".join(lines) + "\n"

"""What the trainer did beyond a plain update, as progress lines: one line per event, never one
per iteration.

The events are those a history record (train.history.Record) marks: a stall (`escape`: the
soft smooth phase, or an unguarded one, from the best iterate if the current one is worse
(`from_best`); `restart`: back to the best iterate; `reinit`: fresh
random weights, a fresh attempt; `warm_start`: the warm start, at each attempt's first stall;
`polish`: the best iterate polished, at a later one) and a vanished
critical gradient (`zero_gradient`: theta_c climbed the best reachable critical predicate,
`reachable`, or none had a gradient and the soft smooth phase ran, `soft_b`).  A stall happens at
most once per stall window; a vanished gradient may recur every iteration, so after its line the
next one waits `every` iterations and says how often it happened meanwhile.
"""

from __future__ import annotations

LOG_EVERY = 50  # the plain log's line interval, also the least gap between two lines of one recurring event


def _soft(record) -> str:
    return f"soft smooth phase (b = {record.soft_b:.3g})"


class Events:
    """Turns the records of one run, in order, into event lines."""

    def __init__(self, stall_iterations: int | None = None, every: int = LOG_EVERY):
        self.window, self.every = stall_iterations, every
        self._shown: dict[str, int] = {}   # recurring event -> iteration of its last line
        self._count: dict[str, int] = {}   # ... -> occurrences since that line (it included)

    def lines(self, record, best: float | None = None) -> list[str]:
        """The lines for `record` (usually none); `best` is the best robustness so far, if known."""
        j = record.iteration
        out = []
        if record.escape or record.restart or record.reinit or record.warm_start is not None or record.polish is not None:
            out.append(f"iteration {j}: {self._stall(best)} -> {self._stall_action(record, best)}")
        if record.zero_gradient:
            kind = "reachable" if record.reachable else "vanished"
            line = self._recurring(kind, j)
            if line is not None:
                out.append(line + self._vanished_action(record))
        return out

    def _stall(self, best: float | None) -> str:
        window = f" for {self.window} iterations" if self.window else ""
        at = f" (best {best:.6g})" if best is not None else ""
        return f"stall: no improvement of the robustness{window}{at}"

    @staticmethod
    def _stall_action(record, best: float | None) -> str:
        for what, handed in (("warm start (plan, imitate, climb)", record.warm_start),
                             ("polish of the best iterate (plan from its own actions, imitate)", record.polish)):
            if handed is not None and record.method == "done":
                return f"{what}: its weights satisfy the spec, robustness {handed:.6g}; training stops"
            if handed is not None:
                return f"{what}, Algorithm 1 goes on from robustness {handed:.6g}"
        if record.restart:
            return "back to the best iterate with fresh Adam moments (stall restart)"
        if record.reinit:
            return (f"fresh random initial weights, draw {record.reinit}: a fresh attempt, with its own "
                    f"stall window and warm start (stall reinit; the best iterate is kept)")
        start = " from the best iterate (fresh Adam moments)" if record.from_best else ""
        if record.soft_b is not None:
            return _soft(record) + f"{start} this iteration, unguarded (stall escape)"
        return f"this iteration's smooth phase runs unguarded{start} (stall escape)"

    def _recurring(self, kind: str, j: int) -> str | None:
        """The head of an event line, or None while the event's last line is recent."""
        self._count[kind] = self._count.get(kind, 0) + 1
        last = self._shown.get(kind)
        if last is not None and j - last < self.every:
            return None
        n = self._count[kind]
        self._shown[kind], self._count[kind] = j, 0
        head = f"iteration {j}: the critical gradient vanished (its predicate reads a state no parameter changes)"
        if last is not None and n > 1:
            head += f", {n} times since iteration {last}"
        return head

    @staticmethod
    def _vanished_action(record) -> str:
        if record.reachable:
            return " -> climbing the best critical predicate among the reachable states"
        if record.soft_b is not None:
            return " and no reachable one has a gradient -> " + _soft(record)
        return f" and no reachable one has a gradient -> {record.method} update"

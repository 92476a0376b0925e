"""The critical predicate's value is differentiable w.r.t. the state at the critical time."""

import torch

from stlsynth.semantics import compile_spec, critical
from stlsynth.spec import parse_formula


def test_gradient_of_critical_predicate_wrt_state_at_critical_time():
    cs = compile_spec(parse_formula("eventually[0,3] (2*x - y^2 > 1) and always[0,3] (x + y < 10)"))
    traces = torch.tensor([[[1.0, 0.5], [2.0, 1.0], [1.5, 0.2], [0.3, 0.1]]], dtype=torch.float64)
    c = critical(cs, traces, ["x", "y"])
    k = int(c.time[0])
    s = traces[:, k].clone().requires_grad_(True)
    value = cs.predicate_value(int(c.pred[0]), {"x": s[:, 0], "y": s[:, 1]})
    assert value.item() == c.value.item()  # same number, recomputed from the state at k*
    value.sum().backward()
    x, y = traces[0, k]
    assert torch.allclose(s.grad[0], torch.tensor([2.0, -2 * float(y)], dtype=torch.float64))

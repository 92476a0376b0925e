"""The shipped case studies (`specs/*/task.toml`) against the reference implementation.

* every task loads, its spec's signals are model states, and a few closed-loop steps run;
* every shipped model's compiled step equals a hand-written numpy plant (float64, 1e-12);
* the reference controller weights (`tests/data/reference/*.json`, copied from
  `shared/reference/data/`) reproduce `shared/reference/data/regression_values.md`: the minimum
  unnormalised robustness over the task's training states, the per-state values where listed,
  the critical predicate and step, and the first and last states of the centre trajectory.

The regression file prints 10 significant digits, so values are compared as
`|got - expected| <= 1e-9*|expected| + 1e-10`.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pytest
import torch

from stlsynth.dynamics import build_controller, load_weights_json, rollout
from stlsynth.semantics import critical
from stlsynth.task import load_task

REPO = Path(__file__).parents[1]
TASKS = sorted((REPO / "specs").glob("*/task.toml"))
LOCAL_DATA = Path(__file__).parent / "data" / "reference"
SHARED_DATA = Path(__file__).parents[1].parent / "shared" / "reference" / "data"

RTOL, ATOL = 1e-9, 1e-10


def close(got: float, expected: float) -> bool:
    return abs(got - expected) <= RTOL * abs(expected) + ATOL


def weights_file(name: str) -> Path:
    """The reference weights: the repo's copy, else the shared reference folder, else skip."""
    for folder in (LOCAL_DATA, SHARED_DATA):
        if (folder / name).is_file():
            return folder / name
    pytest.skip(f"reference weights {name} not available")


def task_id(path: Path) -> str:
    return path.parent.name


# ------------------------------------------------------------------ every shipped task

def test_tasks_are_shipped():
    names = {task_id(p) for p in TASKS}
    assert {"dubins_10", "dubins_1000", "quad_landing", "quad12_hoops", "multi_dubins10",
            "linear2d_noisy", "linear2d_noisefree"} <= names


@pytest.mark.parametrize("path", TASKS, ids=task_id)
def test_task_loads_and_simulates(path):
    task = load_task(path)
    n, m = len(task.states), len(task.model.actions)
    assert task.steps == task.spec.horizon
    assert set(task.spec.signals) <= set(task.states)
    assert task.config.plot is not None
    cs = task.compiled_spec()
    assert len(cs.predicates) > 0
    wp = task.config.train.waypoints
    assert all(len(p) == len(wp.coordinates) for p in wp.points)

    s0 = task.train_states()
    assert s0.dtype == torch.float64 and s0.shape[1] == n
    ctrl = build_controller(task.config.controller, n, m, task.steps, seed=0)
    std = task.process_std()
    gen = torch.Generator().manual_seed(0) if std is not None else None
    with torch.no_grad():
        states, actions = rollout(task.dynamics(), ctrl, s0, min(5, task.steps),
                                  process_std=std, generator=gen)
    assert states.shape == (s0.shape[0], min(5, task.steps) + 1, n)
    assert actions.shape == (s0.shape[0], min(5, task.steps), m)
    assert torch.isfinite(states).all()
    assert torch.equal(states[:, 0], s0)


# ----------------------------------------------- compiled models vs hand-written numpy

def np_dubins(s, a):
    v = np.tanh(0.5 * a[:, 0]) + 1
    return np.stack([s[:, 0] + 0.1 * v * np.cos(a[:, 1]), s[:, 1] + 0.1 * v * np.sin(a[:, 1])], 1)


def np_quad6_platform(s, a):
    x, y, z, vx, vy, vz, xf = s.T
    return np.stack([
        x + 0.05 * vx, y + 0.05 * vy, z + 0.05 * vz,
        vx + 0.4905 * np.tan(0.1 * np.tanh(a[:, 0] / 10)),
        vy - 0.4905 * np.tan(0.1 * np.tanh(a[:, 1] / 10)),
        vz + 0.05 * 2 * np.tanh(a[:, 2] / 10),
        xf + 0.05 * a[:, 3],
    ], 1)


def np_quad12(s, a):
    m, g, l, Jx, Jy, Jz = 1.4, 9.81, 0.3273, 0.054, 0.054, 0.104
    k1 = 3 * m * g / 4
    k2 = 1.5 * l * k1
    M = np.array([[k1, k1, k1, k1], [0, -l * k1, 0, l * k1], [l * k1, 0, -l * k1, 0],
                  [-k2, k2, -k2, k2]])
    delta = 0.5 * (np.tanh(a / 10) + 1)          # [front, right, back, left]
    F, t_phi, t_theta, t_psi = (delta @ M.T).T
    s = s.copy()
    for _ in range(100):
        x, y, z, u, v, w, ph, th, ps, p, q, r = s.T
        c, sn = np.cos, np.sin
        ds = np.stack([
            c(th) * c(ps) * u + (sn(ph) * sn(th) * c(ps) - c(ph) * sn(ps)) * v
            + (c(ph) * sn(th) * c(ps) + sn(ph) * sn(ps)) * w,
            c(th) * sn(ps) * u + (sn(ph) * sn(th) * sn(ps) + c(ph) * c(ps)) * v
            + (c(ph) * sn(th) * sn(ps) - sn(ph) * c(ps)) * w,
            sn(th) * u - sn(ph) * c(th) * v - c(ph) * c(th) * w,
            r * v - q * w - g * sn(th),
            p * w - r * u + g * c(th) * sn(ph),
            q * u - p * v + g * c(th) * c(ph) - F / m,
            p + sn(ph) * np.tan(th) * q + c(ph) * np.tan(th) * r,
            c(ph) * q - sn(ph) * r,
            sn(ph) / c(th) * q + c(ph) / c(th) * r,
            (Jy - Jz) / Jx * q * r + t_phi / Jx,      # rigid-body sign (the paper prints a minus)
            (Jz - Jx) / Jy * p * r + t_theta / Jy,
            (Jx - Jy) / Jz * p * q + t_psi / Jz,
        ], 1)
        s = s + 0.001 * ds
    return s


def np_multi_dubins10(s, a):
    v = np.tanh(0.5 * a[:, 0::2]) + 1
    th = a[:, 1::2]
    out = np.empty_like(s)
    out[:, 0::2] = s[:, 0::2] + 0.1 * 4 / 1.5 * v * np.cos(th)
    out[:, 1::2] = s[:, 1::2] + 0.1 * 4 / 1.5 * v * np.sin(th)
    return out


def np_linear2d(s, a):
    return s + 0.1 * 4 * np.tanh(0.5 * a)


PLANTS = {  # task -> (numpy step, state scale, action scale)
    "dubins_1000": (np_dubins, 50.0, 5.0),
    "quad_landing": (np_quad6_platform, 20.0, 30.0),
    "quad12_hoops": (np_quad12, 0.3, 5.0),
    "multi_dubins10": (np_multi_dubins10, 6.0, 5.0),
    "linear2d_noisy": (np_linear2d, 1.0, 5.0),
}


@pytest.mark.parametrize("name", sorted(PLANTS))
def test_model_step_matches_numpy(name):
    plant, s_scale, a_scale = PLANTS[name]
    task = load_task(REPO / "specs" / name / "task.toml")
    dyn = task.dynamics()
    rng = np.random.default_rng(7)
    n, m = len(task.states), len(task.model.actions)
    s = rng.uniform(-s_scale, s_scale, (64, n))
    a = rng.normal(0.0, a_scale, (64, m))
    got = dyn.step(torch.from_numpy(s), torch.from_numpy(a))
    assert got.dtype == torch.float64
    np.testing.assert_allclose(got.numpy(), plant(s, a), rtol=1e-12, atol=1e-12)


# --------------------------------------------------------- reference regression values

@dataclass(frozen=True)
class Case:
    """One row of regression_values.md (unnormalised robustness, the tasks' semantics)."""

    task: str
    weights: str
    rho: float                                   # min over the training states
    k: int                                       # critical step at the worst state
    atoms: tuple                                 # acceptable critical predicates: (coeffs, const) of c.s + d
    s1: tuple                                    # first state from the centre
    sK: tuple                                    # last state from the centre
    per_state: dict = field(default_factory=dict)  # leading coordinates of s0 -> rho


def atom(const: float, **coeffs: float):
    return (coeffs, const)


QUAD12_THETA0 = Case(
    "quad12_hoops", "quad12_theta0.json", -13.95643925, 30,
    (atom(3.5, z=-1.0),),                         # c6: z <= 3.5 (red hoop top)
    (5.42290107e-06, 6.29289179e-05, 0.02475690862, -5.863358628e-06, -5.97206074e-05,
     -0.5001434745, 0.005289926249, -0.0004533509583, -0.0009088041956, 0.1068604766,
     -0.009236728599, -0.01833571336),
    (12.26281687, 1.351512401, 30.24460871, -7.473704573, 5.843514024, -6.259878597,
     -0.2027371636, -0.629737192, -8.793571151, -1.472873828, 0.3535987327, -1.695599753),
    {(0.1, 0.1, 0.1): -13.46184613, (0.1, 0.1, -0.1): -12.26954973,
     (0.1, -0.1, 0.1): -13.30805328, (0.1, -0.1, -0.1): -13.20620099,
     (-0.1, 0.1, 0.1): -13.01666052, (-0.1, 0.1, -0.1): -12.98208279,
     (-0.1, -0.1, 0.1): -13.95643925, (-0.1, -0.1, -0.1): -13.83067422,
     (0.0, 0.0, 0.0): -13.14188062},
)

QUAD6_THETA0 = Case(
    "quad_landing", "quad6_platform_theta0.json", -67.53668107, 1100,
    (atom(1.0, x=1.0, xf=-1.0),),                 # b2: x - xf >= -1
    (-40, 0, 0, -0.0001322565867, 9.173763688e-05, 0.001401655522, 10.01002742),
    (-70.69666227, 20.20998945, 51.1417109, -0.7764184108, 0.555423913, 1.309882622, 11.39906055),
    {(-39.9, 0.1): {10.1: -67.29951258, 9.9: -67.12796427},
     (-40.1, -0.1): {10.1: -67.53668107, 9.9: -67.36548817},
     (-39.9, -0.1): {10.1: -67.31390067, 9.9: -67.1426529},
     (-40.1, 0.1): {10.1: -67.5222131, 9.9: -67.35072378},
     (-40.0, 0.0): {10.0: -67.33240457}},
)

QUAD6_FINAL = Case(
    "quad_landing", "quad6_platform_theta_final.json", 0.001562249149, 1364,
    (atom(1.0, vy=1.0),),                         # b10: vy >= -1
    (-40, 0, 0, 0.001271397245, 0.002703353542, 0.003039298504, 10.02054517),
    (44.42729893, -6.878627384, -7.229932323, 2.168467475, -1.233399553, -1.206884878, 30.5873911),
    {(-39.9, 0.1): {10.1: 0.00553124472, 9.9: 0.006969510766},
     (-40.1, -0.1): {10.1: 0.006828875642, 9.9: 0.006582373208},
     (-39.9, -0.1): {10.1: 0.01222294276, 9.9: 0.01027897878},
     (-40.1, 0.1): {10.1: 0.001835247499, 9.9: 0.001562249149},
     (-40.0, 0.0): {10.0: 0.006909024411}},
)


def dubins(K, weights, rho, k, atom_, s1, sK):
    return Case(f"dubins_{K}", weights, rho, k, (atom_,), s1, sK)


# Dubins predicates (value = c.s + d), named as in the reference code: obstacle a1 x <= 0.03K,
# a4 y >= 0.07K; goal b2 x >= 0.0875K, b3 y <= 0.0925K, b4 y >= 0.0875K.
DUBINS = [
    dubins(10, "dubins_K10_50_100_theta0.json", -1.765902617, 9, atom(-0.875, x=1.0),
           (0.08042853727, 0.1823334394), (-0.9181324764, 1.191325588)),
    dubins(10, "dubins_K10_theta_final.json", 0.001176171383, 10, atom(-0.875, y=1.0),
           (0.1540878909, 0.1260852899), (0.8800202151, 0.8761761714)),
    dubins(50, "dubins_K10_50_100_theta0.json", -0.2676692415, 50, atom(-4.375, x=1.0),
           (0.08042853727, 0.1823334394), (4.107330758, 4.766059815)),
    dubins(50, "dubins_K50_theta_final.json", 0.00828853152, 29, atom(-3.5, y=1.0),
           (0.0362793266, 0.1960114238), (4.810971406, 4.558417567)),
    dubins(100, "dubins_K10_50_100_theta0.json", -1.808841737, 56, atom(3.0, x=-1.0),
           (0.08042853727, 0.1823334394), (9.95323116, 8.257237253)),
    dubins(100, "dubins_K100_theta_final.json", 0.005570313416, 59, atom(-7.0, y=1.0),
           (-0.07776500668, 0.1835964944), (8.768039962, 8.95851387)),
    dubins(500, "dubins_K500_1000_theta0.json", -63.00967415, 450, atom(-43.75, y=1.0),
           (-0.1999980816, -0.0008741569873), (96.01628753, -21.42983001)),
    dubins(500, "dubins_K500_theta_final.json", 0.06060108413, 500, atom(-43.75, x=1.0),
           (-0.1457317918, 0.1369753317), (43.81060108, 46.11725404)),
    dubins(1000, "dubins_K500_1000_theta0.json", -126.2910769, 900, atom(-87.5, y=1.0),
           (-0.1999980816, -0.0008741569873), (193.6330834, -43.13138859)),
    dubins(1000, "dubins_K1000_theta_final.json", 0.02073277608, 990, atom(92.5, y=-1.0),
           (-0.1901020443, 0.06213862977), (89.52663056, 93.19131751)),
]

# Noisy 2-D system, evaluated noise-free from (-1, -1).  p8: y <= -0.5 (Goal1's top edge);
# p18: x <= -0.4 and p20: y <= -0.4 (octagon faces, tied for the initial guess).
LINEAR2D = [
    Case("linear2d_noisefree", "noisy2d_theta0.json", -0.3966799462, 25,
         (atom(-0.4, x=-1.0), atom(-0.4, y=-1.0)),
         (-0.9601328022, -0.9601328022), (0.9534926946, 0.9534926946)),
    Case("linear2d_noisefree", "noisy2d_noisefree_theta_final.json", 0.1180493713, 13,
         (atom(-0.5, y=-1.0),), (-0.8111309455, -1.008034597), (0.4161105504, 1.011359178)),
    Case("linear2d_noisy", "noisy2d_noisy_theta_final.json", 0.06739755596, 11,
         (atom(-0.5, y=-1.0),), (-0.6951494287, -1.019688311), (0.3591051509, 1.283468009)),
]

CASES = [QUAD12_THETA0, QUAD6_THETA0, QUAD6_FINAL, *DUBINS, *LINEAR2D]


def case_id(c: Case) -> str:
    return f"{c.task}-{c.weights.removesuffix('.json')}"


def affine_form(cs, pred_id: int, states: list[str]) -> tuple[np.ndarray, float]:
    """(c, d) of an affine predicate value c.s + d, probed at 0 and the unit vectors."""
    n = len(states)
    probe = torch.cat([torch.zeros(1, n, dtype=torch.float64), torch.eye(n, dtype=torch.float64)])
    v = cs.predicate_value(pred_id, {s: probe[:, i] for i, s in enumerate(states)}).numpy()
    return v[1:] - v[0], float(v[0])


def per_state_expected(case: Case, s0: torch.Tensor, states: list[str]) -> float:
    key = tuple(round(float(v), 6) for v in s0[:3]) if case.task == "quad12_hoops" else None
    if key is not None:
        return case.per_state[key]
    xy = (round(float(s0[states.index("x")]), 6), round(float(s0[states.index("y")]), 6))
    return case.per_state[xy][round(float(s0[states.index("xf")]), 6)]


@pytest.fixture(scope="module")
def loaded_tasks():
    cache = {}

    def get(name):
        if name not in cache:
            task = load_task(REPO / "specs" / name / "task.toml")
            cache[name] = (task, task.dynamics(), task.compiled_spec())
        return cache[name]

    return get


@pytest.mark.parametrize("case", CASES, ids=case_id)
def test_reference_weights_reproduce_regression_values(case, loaded_tasks):
    task, dyn, cs = loaded_tasks(case.task)
    states = task.states
    ctrl = load_weights_json(weights_file(case.weights), len(states), len(task.model.actions), task.steps)
    s0 = task.train_states()
    with torch.no_grad():
        traj, _ = rollout(dyn, ctrl, s0, task.steps)  # noise off: deterministic evaluation
        res = critical(cs, traj, states)
    assert traj.dtype == torch.float64 and traj.shape[1] == task.steps + 1

    # minimum over the training states, and the per-state values where the table lists them
    values = res.value.numpy()
    worst = int(np.argmin(values))
    assert close(float(values[worst]), case.rho), (float(values[worst]), case.rho)
    if case.per_state:
        assert len(values) == 9
        for i in range(len(values)):
            expected = per_state_expected(case, s0[i], states)
            assert close(float(values[i]), expected), (s0[i].tolist(), float(values[i]), expected)

    # the critical predicate and step at the worst state
    assert int(res.time[worst]) == case.k
    c, d = affine_form(cs, int(res.pred[worst]), states)
    matches = []
    for coeffs, const in case.atoms:
        want = np.array([coeffs.get(s, 0.0) for s in states])
        matches.append(np.allclose(c, want, rtol=0, atol=1e-12) and abs(d - const) <= 1e-12 * max(1, abs(const)))
    assert any(matches), (cs.predicate_text(int(res.pred[worst])), c, d)

    # first and last states of the centre trajectory
    centre = int(torch.argmin((s0 - s0.mean(0)).abs().sum(1)))
    for got, want in ((traj[centre, 1], case.s1), (traj[centre, -1], case.sK)):
        assert len(want) == len(states)
        for g, w in zip(got.tolist(), want):
            assert close(g, w), (got.tolist(), want)


def test_local_weights_equal_shared_copy():
    """tests/data/reference/*.json are verbatim copies of the shared reference data."""
    if not SHARED_DATA.is_dir():
        pytest.skip("shared reference data folder not available")
    names = sorted({c.weights for c in CASES})
    for name in names:
        local = LOCAL_DATA / name
        assert local.is_file(), name
        assert json.loads(local.read_text()) == json.loads((SHARED_DATA / name).read_text()), name


def test_multi_dubins10_spec_structure():
    """No reference weights exist for the 10-car task: check its spec and waypoints against 5.2."""
    task = load_task(REPO / "specs" / "multi_dubins10" / "task.toml")
    states, n = task.states, len(task.states)
    assert states == [f"{c}{i}" for i in range(1, 11) for c in "xy"]
    assert task.steps == 60
    cs = task.compiled_spec()
    forms = set()
    for pid in range(len(cs.predicates)):
        c, d = affine_form(cs, pid, states)
        forms.add((tuple(np.round(c, 12)), round(d, 12)))
    assert len(cs.predicates) == 40 + 45 * 4 == len(forms)

    L, d0, spacing = 12.0, 1.35, 2.13
    starts = [(L - (i - 0.5) * spacing, d0) for i in range(1, 6)] + [(d0, d0 + (i - 0.5) * spacing) for i in range(1, 6)]
    goals = [((i - 0.5) * spacing, L - d0) for i in range(1, 6)] + [(L - d0, L - d0 - (i - 0.5) * spacing) for i in range(1, 6)]
    expected = set()
    unit = np.eye(n)
    for i in range(10):
        for j in range(i + 1, 10):
            for axis in (0, 1):
                diff = unit[2 * i + axis] - unit[2 * j + axis]
                expected.add((tuple(np.round(diff, 12)), -0.5))
                expected.add((tuple(np.round(-diff, 12)), -0.5))
        for axis in (0, 1):
            centre = goals[i][axis]
            expected.add((tuple(unit[2 * i + axis]), round(-(centre - 0.45), 12)))
            expected.add((tuple(-unit[2 * i + axis]), round(centre + 0.45, 12)))
    assert forms == expected

    s0 = task.train_states()
    assert s0.shape == (1, 20)
    np.testing.assert_allclose(s0[0].numpy(), np.ravel(starts), atol=1e-12)
    wp = task.config.train.waypoints
    assert wp.coordinates == states and len(wp.points) == 60 and wp.scale == 1.0
    path = np.array(wp.points)
    np.testing.assert_allclose(path[0], np.ravel(starts), atol=1e-11)
    np.testing.assert_allclose(path[-1], np.ravel(goals), atol=1e-11)
    np.testing.assert_allclose(np.diff(path, axis=0), np.tile((path[-1] - path[0]) / 59, (59, 1)), atol=1e-11)

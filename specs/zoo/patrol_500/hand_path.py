"""The warm start of patrol_500's witness: actions that follow a hand-drawn periodic path
A (0.5, 0.5) -> (2.5, 6.5) -> B (8.5, 8.5) -> (6.5, 2.5) -> A, 15 steps per leg (a 60-step
cycle, inside the 100-step windows), for the single integrator x += 0.25*2*tanh(a).

    python specs/zoo/patrol_500/hand_path.py > specs/zoo/patrol_500/hand_path.csv
"""
import math

cycle = [(0.5, 0.5), (2.5, 6.5), (8.5, 8.5), (6.5, 2.5)]
legs, per_leg, steps = len(cycle), 15, 500
print("k,a1,a2")
for k in range(steps):
    leg = (k // per_leg) % legs
    (x0, y0), (x1, y1) = cycle[leg], cycle[(leg + 1) % legs]
    vx, vy = (x1 - x0) / (per_leg * 0.25), (y1 - y0) / (per_leg * 0.25)  # velocity, |v| <= 1.6 < 2
    print(f"{k},{math.atanh(vx / 2)!r},{math.atanh(vy / 2)!r}")

"""The warm start of two_doors' witness: actions that follow a hand-drawn path
start -> key 1 -> through door 1 -> key 2 -> through door 2 -> goal, at most 0.5 per axis
per step, for the single integrator x += 0.25*2*tanh(a).

    python specs/zoo/two_doors/hand_path.py > specs/zoo/two_doors/hand_path.csv
"""
import math

legs = [((1, 2), (1, 8.5), 16), ((1, 8.5), (2.5, 5), 9), ((2.5, 5), (4.5, 5), 5),
        ((4.5, 5), (5.5, 1), 10), ((5.5, 1), (6.5, 5), 10), ((6.5, 5), (8.5, 5), 5),
        ((8.5, 5), (9.5, 5), 3)]
rows = []
for (x0, y0), (x1, y1), n in legs:
    v = ((x1 - x0) / (n * 0.25), (y1 - y0) / (n * 0.25))
    rows += [v] * n
rows += [(0.0, 0.0)] * (60 - len(rows))
print("k,a1,a2")
for k, (vx, vy) in enumerate(rows):
    print(f"{k},{math.atanh(vx / 2)!r},{math.atanh(vy / 2)!r}")

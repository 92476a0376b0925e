"""An LQR witness for cartpole_balance: the discrete LQR gain of the model linearised at the
upright rest point (Q = diag(1, 1, 10, 1), R = 0.1, dt = 0.05), written as an MLP of the task's
architecture ([5, 20, 1], tanh) whose first hidden unit carries u = -K s in its near-linear range
(scaled by 1e-3, unscaled by the output layer) and whose other units are zero.  The plant applies
F = 10*tanh(a), so a = -K s / 10 is the LQR force while it is small.

    PYTHONPATH=. python specs/zoo/cartpole_balance/lqr_witness.py > specs/zoo/cartpole_balance/witness/controller.json
"""
import json
import math

import numpy as np
import scipy.linalg

g, mc, mp, lh, dt = 9.8, 1.0, 0.1, 0.5, 0.05
den = lh * (4 / 3 - mp / (mc + mp))
# linearised at th = thd = 0: thdd = (g th - F/(mc+mp))/den, xdd = F/(mc+mp) - mp lh thdd/(mc+mp)
A = np.zeros((4, 4)); B = np.zeros((4, 1))
A[0, 1] = A[2, 3] = 1
A[3, 2] = g / den; B[3, 0] = -1 / ((mc + mp) * den)
A[1, 2] = -mp * lh * A[3, 2] / (mc + mp); B[1, 0] = 1 / (mc + mp) - mp * lh * B[3, 0] / (mc + mp)
Ad = scipy.linalg.expm(A * dt)
Bd = sum(np.linalg.matrix_power(A * dt, k) / math.factorial(k + 1) for k in range(20)) @ B * dt
Q, R = np.diag([1.0, 1.0, 10.0, 1.0]), np.array([[0.1]])
P = scipy.linalg.solve_discrete_are(Ad, Bd, Q, R)
K = np.linalg.solve(R + Bd.T @ P @ Bd, Bd.T @ P @ Ad)  # F = -K s
eps, hidden = 1e-3, 20
w1 = np.zeros((hidden, 5)); w1[0, :4] = -eps * K[0] / 10  # a = -K s / 10 (tanh(a) ~ a)
w2 = np.zeros((1, hidden)); w2[0, 0] = 1 / eps
print(json.dumps({"format": "stlsynth-controller-json", "version": 1,
                  "inputs": ["x", "xd", "th", "thd"], "time_input": "normalized", "horizon": 100,
                  "outputs": ["a"],
                  "layers": [{"weight": w1.tolist(), "bias": [0.0] * hidden, "activation": "tanh"},
                             {"weight": w2.tolist(), "bias": [0.0], "activation": "linear"}]}))

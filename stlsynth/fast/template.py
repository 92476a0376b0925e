# Generic numba kernels, appended to the generated model source (see build.py), which defines
# rhs(s, a, out), rhs_jac(s, a, out, Fs, Fa) and the constants N_STATE, N_ACTION, CONTINUOUS,
# METHOD (0 Euler, 1 RK4), SUBSTEPS, H (= dt / SUBSTEPS).  This file is valid Python on its own
# only as text: it is never imported directly.
#
# Controllers: kind 0 = MLP over a flat parameter vector (per layer: weight row-major, then
# bias; tanh hidden layers, linear output; the time feature k * tscale is the last input when
# tmode = 1); kind 1 = open loop (theta = actions [K, m] row-major).


@njit(cache=True)
def step(s, a, out, w):
    """One control period; w = work buffer [6, N_STATE]."""
    if not CONTINUOUS:
        rhs(s, a, out)
        return
    cur = w[0]
    f = w[1]
    for i in range(N_STATE):
        cur[i] = s[i]
    for _ in range(SUBSTEPS):
        if METHOD == 0:
            rhs(cur, a, f)
            for i in range(N_STATE):
                cur[i] += H * f[i]
        else:
            k1, k2, k3, tmp = w[2], w[3], w[4], w[5]
            rhs(cur, a, k1)
            for i in range(N_STATE):
                tmp[i] = cur[i] + 0.5 * H * k1[i]
            rhs(tmp, a, k2)
            for i in range(N_STATE):
                tmp[i] = cur[i] + 0.5 * H * k2[i]
            rhs(tmp, a, k3)
            for i in range(N_STATE):
                tmp[i] = cur[i] + H * k3[i]
            rhs(tmp, a, f)
            for i in range(N_STATE):
                cur[i] = cur[i] + (H / 6.0) * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + f[i])
    for i in range(N_STATE):
        out[i] = cur[i]


@njit(cache=True)
def _eval_jac(x, Jx_s, Jx_a, a, f, Fs, Fa, Ks, Ka):
    """f = rhs(x, a) and its total Jacobians w.r.t. the step's (s0, a): K = Fs Jx (+ Fa)."""
    n, m = N_STATE, N_ACTION
    Fs[:, :] = 0.0
    Fa[:, :] = 0.0
    rhs_jac(x, a, f, Fs, Fa)
    jac_chain(Fs, Fa, Jx_s, Jx_a, Ks, Ka)


@njit(cache=True)
def step_jac(s, a, out, Js, Ja, w):
    """out = step(s, a); Js = d out / d s [n, n], Ja = d out / d a [n, m]; w: see make_work."""
    n, m = N_STATE, N_ACTION
    Fs, Fa = w.Fs, w.Fa
    if not CONTINUOUS:
        Js[:, :] = 0.0
        Ja[:, :] = 0.0
        rhs_jac(s, a, out, Js, Ja)
        return
    cur, f, tmp = w.cur, w.f, w.tmp
    for i in range(n):
        cur[i] = s[i]
        for j in range(n):
            Js[i, j] = 1.0 if i == j else 0.0
        for j in range(m):
            Ja[i, j] = 0.0
    for _ in range(SUBSTEPS):
        if METHOD == 0:
            _eval_jac(cur, Js, Ja, a, f, Fs, Fa, w.K1s, w.K1a)
            for i in range(n):
                cur[i] += H * f[i]
                for j in range(n):
                    Js[i, j] += H * w.K1s[i, j]
                for j in range(m):
                    Ja[i, j] += H * w.K1a[i, j]
        else:
            _eval_jac(cur, Js, Ja, a, w.k1, Fs, Fa, w.K1s, w.K1a)
            for i in range(n):
                tmp[i] = cur[i] + 0.5 * H * w.k1[i]
                for j in range(n):
                    w.Ts[i, j] = Js[i, j] + 0.5 * H * w.K1s[i, j]
                for j in range(m):
                    w.Ta[i, j] = Ja[i, j] + 0.5 * H * w.K1a[i, j]
            _eval_jac(tmp, w.Ts, w.Ta, a, w.k2, Fs, Fa, w.K2s, w.K2a)
            for i in range(n):
                tmp[i] = cur[i] + 0.5 * H * w.k2[i]
                for j in range(n):
                    w.Ts[i, j] = Js[i, j] + 0.5 * H * w.K2s[i, j]
                for j in range(m):
                    w.Ta[i, j] = Ja[i, j] + 0.5 * H * w.K2a[i, j]
            _eval_jac(tmp, w.Ts, w.Ta, a, w.k3, Fs, Fa, w.K3s, w.K3a)
            for i in range(n):
                tmp[i] = cur[i] + H * w.k3[i]
                for j in range(n):
                    w.Ts[i, j] = Js[i, j] + H * w.K3s[i, j]
                for j in range(m):
                    w.Ta[i, j] = Ja[i, j] + H * w.K3a[i, j]
            _eval_jac(tmp, w.Ts, w.Ta, a, f, Fs, Fa, w.K4s, w.K4a)
            for i in range(n):
                cur[i] = cur[i] + (H / 6.0) * (w.k1[i] + 2.0 * w.k2[i] + 2.0 * w.k3[i] + f[i])
                for j in range(n):
                    Js[i, j] += (H / 6.0) * (w.K1s[i, j] + 2.0 * w.K2s[i, j] + 2.0 * w.K3s[i, j] + w.K4s[i, j])
                for j in range(m):
                    Ja[i, j] += (H / 6.0) * (w.K1a[i, j] + 2.0 * w.K2a[i, j] + 2.0 * w.K3a[i, j] + w.K4a[i, j])
    for i in range(n):
        out[i] = cur[i]


# ---------------------------------------------------------------------------- controller

@njit(cache=True)
def mlp_forward(theta, widths, tmode, tfeat, s, acts, out):
    """acts[0] = input, acts[l] = tanh output of hidden layer l; out = raw actions."""
    L = widths.shape[0] - 1
    n_in = widths[0]
    for i in range(N_STATE):
        acts[0, i] = s[i]
    if tmode == 1:
        acts[0, n_in - 1] = tfeat
    off = 0
    for l in range(L):
        wi, wo = widths[l], widths[l + 1]
        boff = off + wi * wo
        for o in range(wo):
            z = theta[boff + o]
            row = off + o * wi
            for i in range(wi):
                z += theta[row + i] * acts[l, i]
            if l < L - 1:
                acts[l + 1, o] = math.tanh(z)
            else:
                out[o] = z
        off = boff + wo


@njit(cache=True)
def mlp_offsets(widths):
    L = widths.shape[0] - 1
    offs = np.empty(L + 1, dtype=np.int64)
    offs[0] = 0
    for l in range(L):
        offs[l + 1] = offs[l] + widths[l] * widths[l + 1] + widths[l + 1]
    return offs


@njit(cache=True)
def mlp_vjp(theta, widths, offs, acts, mu, grad, dx, d0, d1):
    """grad += mu^T d out / d theta; dx = mu^T d out / d input (d0, d1: scratch [max width])."""
    L = widths.shape[0] - 1
    wo = widths[L]
    for o in range(wo):
        d0[o] = mu[o]
    for l in range(L - 1, -1, -1):
        wi, wo = widths[l], widths[l + 1]
        off = offs[l]
        boff = off + wi * wo
        for i in range(wi):
            d1[i] = 0.0
        for o in range(wo):
            d = d0[o]
            grad[boff + o] += d
            row = off + o * wi
            for i in range(wi):
                grad[row + i] += d * acts[l, i]
                d1[i] += theta[row + i] * d
        if l > 0:
            for i in range(wi):
                h = acts[l, i]
                d0[i] = d1[i] * (1.0 - h * h)
        else:
            for i in range(wi):
                dx[i] = d1[i]


# ------------------------------------------------------------------------------- kernels

@njit(cache=True, nogil=True)  # nogil: two candidates may run on two Python threads
def rollout_kernel(theta, widths, kind, tmode, tscale, s0, K, noise, has_noise, states, actions):
    """states [B, K+1, n], actions [B, K, m] of the closed loop from s0 [B, n]."""
    B = s0.shape[0]
    m = N_ACTION
    maxw = 1
    for l in range(widths.shape[0]):
        maxw = max(maxw, widths[l])
    acts = np.zeros((widths.shape[0], maxw))
    a = np.zeros(m)
    w = np.zeros((6, N_STATE))
    for b in range(B):
        for i in range(N_STATE):
            states[b, 0, i] = s0[b, i]
        for k in range(K):
            if kind == 0:
                mlp_forward(theta, widths, tmode, k * tscale, states[b, k], acts, a)
            else:
                for j in range(m):
                    a[j] = theta[k * m + j]
            step(states[b, k], a, states[b, k + 1], w)
            if has_noise:
                for i in range(N_STATE):
                    states[b, k + 1, i] += noise[b, k, i]
            for j in range(m):
                actions[b, k, j] = a[j]


# ----------------------------------------------------------------- batch-major (verification)

CHUNK = 32  # trajectories per SIMD block: their activations stay in L1


@njit(cache=True, error_model="numpy")
def mlp_forward_batch(theta, widths, tmode, tfeat, S, acts, z, out, nb):
    """mlp_forward for nb trajectories at once, batch-major: S [n, CHUNK], acts [layers, maxw,
    CHUNK], out [m, CHUNK].  The inner loops run over the batch, so they become SIMD code
    (vtanh instead of libm's tanh); same summation order as mlp_forward."""
    L = widths.shape[0] - 1
    n_in = widths[0]
    for i in range(N_STATE):
        for b in range(nb):
            acts[0, i, b] = S[i, b]
    if tmode == 1:
        for b in range(nb):
            acts[0, n_in - 1, b] = tfeat
    off = 0
    for l in range(L):
        wi, wo = widths[l], widths[l + 1]
        boff = off + wi * wo
        for o in range(wo):
            bias = theta[boff + o]
            for b in range(nb):
                z[b] = bias
            row = off + o * wi
            for i in range(wi):
                wt = theta[row + i]
                for b in range(nb):
                    z[b] += wt * acts[l, i, b]
            if l < L - 1:
                for b in range(nb):
                    acts[l + 1, o, b] = vtanh(z[b])
            else:
                for b in range(nb):
                    out[o, b] = z[b]
        off = boff + wo


@njit(cache=True, parallel=True, error_model="numpy")
def rollout_batch_kernel(theta, widths, kind, tmode, tscale, s0, K, noise, has_noise, states, actions):
    """rollout_kernel for large batches: blocks of CHUNK trajectories over threads, the
    controller evaluated batch-major within a block (the plant step stays per trajectory)."""
    B = s0.shape[0]
    n, m = N_STATE, N_ACTION
    L = widths.shape[0]
    maxw = 1
    for l in range(L):
        maxw = max(maxw, widths[l])
    nblocks = (B + CHUNK - 1) // CHUNK
    for c in prange(nblocks):
        lo = c * CHUNK
        nb = min(CHUNK, B - lo)
        acts = np.zeros((L, maxw, CHUNK))
        z = np.zeros(CHUNK)
        S = np.zeros((n, CHUNK))
        A = np.zeros((m, CHUNK))
        s = np.zeros(n)
        a = np.zeros(m)
        nxt = np.zeros(n)
        w = np.zeros((6, n))
        for b in range(nb):
            for i in range(n):
                S[i, b] = s0[lo + b, i]
                states[lo + b, 0, i] = s0[lo + b, i]
        for k in range(K):
            if kind == 0:
                mlp_forward_batch(theta, widths, tmode, k * tscale, S, acts, z, A, nb)
            else:
                for j in range(m):
                    for b in range(nb):
                        A[j, b] = theta[k * m + j]
            for b in range(nb):
                for i in range(n):
                    s[i] = S[i, b]
                for j in range(m):
                    a[j] = A[j, b]
                    actions[lo + b, k, j] = a[j]
                step(s, a, nxt, w)
                for i in range(n):
                    v = nxt[i]
                    if has_noise:
                        v += noise[lo + b, k, i]
                    S[i, b] = v
                    states[lo + b, k + 1, i] = v


@njit(cache=True, nogil=True)
def replay_jacobians(s0, actions, last, noise, has_noise, S, Js, Ja, w):
    """Re-run the recorded actions to step `last`, keeping states and per-step Jacobians."""
    for i in range(N_STATE):
        S[0, i] = s0[i]
    for k in range(last):
        step_jac(S[k], actions[k], S[k + 1], Js[k], Ja[k], w)
        if has_noise:
            for i in range(N_STATE):
                S[k + 1, i] += noise[k, i]


@njit(cache=True, nogil=True)
def vjp_kernel(theta, widths, kind, tmode, tscale, S, Js, Ja, live, cot, last, grad):
    """grad += sum_q cot[q] . d states / d theta of the sampled trajectories (adjoint sweep).

    lambda_k = cot_k + Js_k^T lambda_{k+1} + [k live] (d pi / d s)^T Ja_k^T lambda_{k+1}
    grad    += [k live] (d pi / d theta)^T Ja_k^T lambda_{k+1}
    """
    n, m = N_STATE, N_ACTION
    Q = live.shape[0]
    maxw = 1
    for l in range(widths.shape[0]):
        maxw = max(maxw, widths[l])
    acts = np.zeros((widths.shape[0], maxw))
    out = np.zeros(m)
    lam = np.zeros(n)
    new = np.zeros(n)
    mu = np.zeros(m)
    dx = np.zeros(maxw)
    d0 = np.zeros(maxw)
    d1 = np.zeros(maxw)
    offs = mlp_offsets(widths)
    for q in range(Q):
        for i in range(n):
            lam[i] = cot[q, last, i]
        for k in range(last - 1, -1, -1):
            for j in range(m):
                acc = 0.0
                for i in range(n):
                    acc += Ja[k, i, j] * lam[i]
                mu[j] = acc
            for j in range(n):
                acc = 0.0
                for i in range(n):
                    acc += Js[k, i, j] * lam[i]
                new[j] = acc
            if live[q, k]:
                if kind == 0:
                    mlp_forward(theta, widths, tmode, k * tscale, S[k], acts, out)
                    mlp_vjp(theta, widths, offs, acts, mu, grad, dx, d0, d1)
                    for j in range(n):
                        new[j] += dx[j]
                else:
                    for j in range(m):
                        grad[k * m + j] += mu[j]
            for i in range(n):
                lam[i] = new[i] + cot[q, k, i]


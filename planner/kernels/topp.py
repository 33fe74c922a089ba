"""Compiled TOPP-RA passes: controllable sets (backward) and the greedy forward pass.

The reference is toppra's own ``TOPPRA(..., solver_wrapper="seidel")``: its Python loop calls the
seidel solver wrapper three times per gridpoint (two stage LPs for each controllable set, one for
the forward step). This module runs the same algorithm over the same stacked stage LPs in one
compiled call, with the same LP method (Seidel's incremental 2-D LP, warm-started with the
previous stage's active constraints; a 1-D LP in u when x is fixed), the same tolerances and the
same numerical safeguards of toppra's reachability algorithm, so the profile is the reference's.

Stage LP at gridpoint i, variables (u, x) = (s'', s'^2):
    a[i, k] u + b[i, k] x + c[i, k] <= 0   for every row k,
    low[i] <= (u, x) <= high[i],
rows 0 and 1 being reserved for the next stage's bounds K[i+1,0] <= x + 2 delta_i u <= K[i+1,1]
(as toppra's seidel wrapper stacks them; ``stack_params`` builds the arrays from toppra
constraint parameters).
"""
from __future__ import annotations

import planner.kernels  # noqa: F401  (chooses the numba cache directory before numba loads)

import math

import numba as nb
import numpy as np

# toppra's seidel solver wrapper's constants
LP_TINY = 1e-10
LP_SMALL = 1e-8
VAR_MIN = -100000000.0
VAR_MAX = 100000000.0
LP_INF = 10000000000.0
# toppra's reachability algorithm's constants (toppra.constants)
ALG_TINY = 1e-8
ALG_SMALL = 1e-5
MAX_TRIES = 10

OK, FAIL_UNCONTROLLABLE, FAIL_FORWARD = 0, 1, 2


def stack_params(params: list, n_grid: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Stage-LP arrays (a, b, c (G, nC), low, high (G, 2)) from toppra constraints' parameter
    tuples ``(a, b, c, F, g, ubound, xbound)``, stacked as toppra's seidel wrapper stacks them."""
    blocks_a, blocks_b, blocks_c = [np.zeros((n_grid, 2))], [np.zeros((n_grid, 2))], [np.zeros((n_grid, 2))]
    low = np.full((n_grid, 2), VAR_MIN)
    high = np.full((n_grid, 2), VAR_MAX)
    for a, b, c, F, g, ubound, xbound in params:
        if a is not None:
            if F.ndim == 2:  # identical F for every stage
                blocks_a.append(a.dot(F.T))
                blocks_b.append(b.dot(F.T))
                blocks_c.append(c.dot(F.T) - g)
            else:
                blocks_a.append(np.einsum("ikm,im->ik", F, a))
                blocks_b.append(np.einsum("ikm,im->ik", F, b))
                blocks_c.append(np.einsum("ikm,im->ik", F, c) - g)
        if ubound is not None:
            low[:, 0] = np.maximum(low[:, 0], ubound[:, 0])
            high[:, 0] = np.minimum(high[:, 0], ubound[:, 1])
        if xbound is not None:
            low[:, 1] = np.maximum(low[:, 1], xbound[:, 0])
            high[:, 1] = np.minimum(high[:, 1], xbound[:, 1])
    stack = lambda blocks: np.ascontiguousarray(np.concatenate(blocks, axis=1))
    return stack(blocks_a), stack(blocks_b), stack(blocks_c), low, high


@nb.njit(cache=True)
def _lp1d(v0, n, a, b, low, high):
    """max v0 x s.t. a[k] x + b[k] <= 0 (k < n), low <= x <= high -> (feasible, x, active row).

    Active row -1 / -2: the low / high bound."""
    cur_min, act_min = low, -1
    cur_max, act_max = high, -2
    for k in range(n):
        if a[k] > LP_TINY:
            x = -b[k] / a[k]
            if x < cur_max:
                cur_max, act_max = x, k
        elif a[k] < -LP_TINY:
            x = -b[k] / a[k]
            if x > cur_min:
                cur_min, act_min = x, k
    if cur_min > cur_max:
        return False, 0.0, 0
    if abs(v0) < LP_TINY or v0 < 0:
        return True, cur_min, act_min
    return True, cur_max, act_max


@nb.njit(cache=True)
def _lp2d(v0, v1, a, b, c, low, high, active, index_map, a1d, b1d, out):
    """Seidel's incremental 2-D LP: max v0 u + v1 x s.t. a u + b x + c <= 0, low <= (u, x) <= high.

    ``active`` (2,) holds the previous solution's active rows, tried first, and is updated.
    Writes (u, x) to ``out``; returns feasibility."""
    nrows = a.shape[0]
    opt = np.empty(2)
    sol_active0, sol_active1 = 0, 0
    for i in range(2):
        if low[i] > high[i]:
            return False
        v = v0 if i == 0 else v1
        if v > LP_TINY:
            opt[i] = high[i]
            if i == 0:
                sol_active0 = -2
            else:
                sol_active1 = -4
        else:
            opt[i] = low[i]
            if i == 0:
                sol_active0 = -1
            else:
                sol_active1 = -3
    if 0 <= active[0] < nrows and 0 <= active[1] < nrows and active[0] != active[1]:
        index_map[0] = active[1]
        index_map[1] = active[0]
        r = 2
        for i in range(nrows):
            if i != active[0] and i != active[1]:
                index_map[r] = i
                r += 1
    else:
        for i in range(nrows):
            index_map[i] = i
    for k in range(nrows):
        i = index_map[k]
        if a[i] * opt[0] + b[i] * opt[1] + c[i] < LP_TINY:
            continue
        sol_active0 = i
        nrm = a[i] ** 2 + b[i] ** 2
        zp0 = -a[i] * c[i] / nrm
        zp1 = -b[i] * c[i] / nrm
        dt0, dt1 = -b[i], a[i]
        v1d = dt0 * v0 + dt1 * v1
        n1d = 4 + k
        for j in range(n1d):
            if j == k:
                aj, bj, cj = -1.0, 0.0, low[0]
            elif j == k + 1:
                aj, bj, cj = 1.0, 0.0, -high[0]
            elif j == k + 2:
                aj, bj, cj = 0.0, -1.0, low[1]
            elif j == k + 3:
                aj, bj, cj = 0.0, 1.0, -high[1]
            else:
                m = index_map[j]
                aj, bj, cj = a[m], b[m], c[m]
            denom = dt0 * aj + dt1 * bj
            if denom > LP_TINY:
                a1d[j] = 1.0
                b1d[j] = (cj + zp1 * bj + zp0 * aj) / denom
            elif denom < -LP_TINY:
                a1d[j] = -1.0
                b1d[j] = -(cj + zp1 * bj + zp0 * aj) / denom
            else:  # parallel to the active line: infeasible unless it holds there
                if cj + zp1 * bj + zp0 * aj > LP_SMALL:
                    return False
                a1d[j] = 0.0
                b1d[j] = -1.0
        ok, t, act = _lp1d(v1d, n1d, a1d, b1d, -LP_INF, LP_INF)
        if not ok:
            return False
        opt[0] = zp0 + t * dt0
        opt[1] = zp1 + t * dt1
        if 0 <= act < k:
            sol_active1 = index_map[act]
        elif act == k:
            sol_active1 = -1
        elif act == k + 1:
            sol_active1 = -2
        elif act == k + 2:
            sol_active1 = -3
        elif act == k + 3:
            sol_active1 = -4
        else:  # the 1-D problem's own far bound: never active in a well-posed stage LP
            return False
    out[0] = opt[0]
    out[1] = opt[1]
    active[0] = sol_active0
    active[1] = sol_active1
    return True


@nb.njit(cache=True)
def toppra_pass(a_in, b_in, c_in, low_in, high_in, deltas, x_start, x_end):
    """TOPP-RA, rest-to-rest or with given squared end velocities.

    Returns (K (G, 2) controllable sets, xs (G,) squared path velocities, us (G-1,) path
    accelerations, code): code OK, FAIL_UNCONTROLLABLE (no controllable set, or the start is
    outside it) or FAIL_FORWARD (the forward pass failed; xs holds NaN from there on)."""
    G, nC = a_in.shape
    N = G - 1
    a = a_in.copy()
    b = b_in.copy()
    c = c_in.copy()
    index_map = np.zeros(nC, dtype=np.int64)
    a1d = np.zeros(nC + 4)
    b1d = np.zeros(nC + 4)
    act_up = np.zeros(2, dtype=np.int64)
    act_down = np.zeros(2, dtype=np.int64)
    out = np.empty(2)
    lo = np.empty(2)
    hi = np.empty(2)
    K = np.zeros((G, 2))
    xs = np.zeros(G)
    us = np.zeros(N)
    K[N, 0] = x_end
    K[N, 1] = x_end
    for i in range(N - 1, -1, -1):
        a[i, 0], b[i, 0], c[i, 0] = -2.0 * deltas[i], -1.0, K[i + 1, 0]
        a[i, 1], b[i, 1], c[i, 1] = 2.0 * deltas[i], 1.0, -K[i + 1, 1]
        lo[0], lo[1] = low_in[i, 0], low_in[i, 1]
        hi[0], hi[1] = high_in[i, 0], high_in[i, 1]
        # highest x (toppra's "lower" solver: objective x - 1e-9 u), then the lowest (its "upper")
        x_upper = out[1] if _lp2d(-1e-9, 1.0, a[i], b[i], c[i], lo, hi, act_down, index_map, a1d, b1d, out) else np.nan
        x_lower = out[1] if _lp2d(1e-9, -1.0, a[i], b[i], c[i], lo, hi, act_up, index_map, a1d, b1d, out) else np.nan
        K[i, 0] = x_lower
        K[i, 1] = x_upper
        if K[i, 0] < 0:
            K[i, 0] = 0.0
        if math.isnan(K[i, 0]) or math.isnan(K[i, 1]):
            return K, xs, us, FAIL_UNCONTROLLABLE
    if x_start + ALG_SMALL < K[0, 0] or K[0, 1] + ALG_SMALL < x_start:
        return K, xs, us, FAIL_UNCONTROLLABLE
    xs[0] = x_start
    tries = 0
    i = 0
    while i < N:
        # forward step: the largest u with x = xs[i] fixed (a 1-D LP in u over every row)
        a[i, 0], b[i, 0], c[i, 0] = -2.0 * deltas[i], -1.0, K[i + 1, 0]
        a[i, 1], b[i, 1], c[i, 1] = 2.0 * deltas[i], 1.0, -K[i + 1, 1]
        x = xs[i]
        for k in range(nC):
            b1d[k] = b[i, k] * x + c[i, k]
        ok, u, _ = _lp1d(2.0 * deltas[i], nC, a[i], b1d, low_in[i, 0], high_in[i, 0])
        if not ok:
            if tries < MAX_TRIES:
                xs[i] = max(xs[i] - ALG_TINY, 0.999 * xs[i])
                tries += 1
            else:
                xs[i + 1:] = np.nan
                return K, xs, us, FAIL_FORWARD
        else:
            tries = 0
            us[i] = u
            x_next = xs[i] + 2 * deltas[i] * us[i]
            x_next = max(x_next - ALG_TINY, 0.9999 * x_next)
            xs[i + 1] = min(K[i + 1, 1], max(K[i + 1, 0], x_next))
            i += 1
    return K, xs, us, OK


def warm() -> None:
    G, nC = 3, 4
    a = np.zeros((G, nC))
    b = np.zeros((G, nC))
    c = np.full((G, nC), -1.0)
    low = np.full((G, 2), VAR_MIN)
    high = np.full((G, 2), VAR_MAX)
    high[:, 1] = 1.0
    toppra_pass(a, b, c, low, high, np.ones(G - 1), 0.0, 0.0)

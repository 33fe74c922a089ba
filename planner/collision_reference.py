"""The numpy reference of the collision checker's compiled bound kernels (``planner.kernels.geometry``).

A ``CollisionChecker`` built with ``compiled=False`` runs these instead of the kernels, with the
same pair tables (the checker's ``_kargs``); the tests compare the two, and python-fcl, against
them. Stages (``planner.collision``): 1. bounding spheres; 2. exact segment distances for
capsule/sphere pairs, and for pairs with a box the separating-axis lower bound and a point-to-box
upper bound. Clearance = distance - margin (m), in the base frame.
"""

from __future__ import annotations

import numpy as np

from collision_models.geometry import segment_distance


def segments(F: np.ndarray, mf: np.ndarray, ma: np.ndarray, mb: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(N, K, 3) ends of the bounding segments of moving bodies (frame indices ``mf``, ends ``ma``,
    ``mb`` in their frames) at N states' frames F (N, 8, 4, 4)."""
    Fk = F[:, mf]  # (N, K, 4, 4)
    R, t = Fk[..., :3, :3], Fk[..., :3, 3]
    A = np.einsum("nkij,kj->nki", R, ma) + t
    B = np.einsum("nkij,kj->nki", R, mb) + t
    return A, B


def pair_bounds(F, mf, ma, mb, mr, mhalf, mbc, mbR, mbh,
                ek, em, ekind, emargin, wp0, wp1, wr, wc, wR, wh, wrad,
                sa, sb, skind, smargin, full, values, band):
    """``kernels.geometry.pair_bounds`` in numpy, same arguments and result: (lb, ub, status) with
    (N, P) clearance bounds, env pairs in the first columns then self pairs, and (N,) status 0 free,
    1 collision, 2 python-fcl needed.

    With ``full`` every pair gets stage-2 bounds. Otherwise pairs whose bounding spheres clear the
    band keep the sphere bound (``values``) or +inf (only the verdict is wanted); their ub is +inf.
    ``ekind`` per env pair: 0 exact capsule/sphere pair, 1 cylinder (enclosing capsule), 2 box with
    an exact moving body, 3 box with an enclosed one, 4 box with an attached box, 5 capsule or sphere
    with an attached box. The reference bounds an attached box by its enclosing capsule (``mbc``,
    ``mbR``, ``mbh`` are the kernel's and unused here): kind 4 as 3, kind 5 as 1; self pairs
    (``skind``) are exact only for two capsules/spheres (kind 0).
    """
    A, B = segments(F, mf, ma, mb)
    N = A.shape[0]
    C = (A + B) * 0.5
    Pe = ek.size
    lb_e = np.full((N, Pe), np.inf); ub_e = np.full((N, Pe), np.inf)
    if Pe:
        e_sum = mhalf[ek] + wrad[em] + emargin
        n_i, p_i = _sphere_stage(C[:, ek] - wc[em], e_sum, (e_sum + band) ** 2, full, values, lb_e)
        if n_i.size:
            k = ek[p_i]; m = em[p_i]
            a, b, r = A[n_i, k], B[n_i, k], mr[k]
            isbox = (ekind[p_i] >= 2) & (ekind[p_i] <= 4)
            lb = np.empty(n_i.size); ub = np.empty(n_i.size)
            cap = ~isbox
            if cap.any():
                sd = segment_distance(a[cap], b[cap], wp0[m[cap]], wp1[m[cap]])
                dd = sd - r[cap] - wr[m[cap]]
                # crossing axes: the penetration depth is unknown, so no finite lower bound
                lb[cap] = np.where(sd > 1e-9, dd, -np.inf)
                ub[cap] = np.where(ekind[p_i[cap]] == 0, dd, np.inf)
            if isbox.any():
                lo, hi = seg_box_bounds(a[isbox], b[isbox], wc[m[isbox]], wR[m[isbox]], wh[m[isbox]])
                lb[isbox] = lo - r[isbox]
                # an attached box is only enclosed by its capsule: the capsule's distance is a
                # lower bound of its own, never an upper one
                ub[isbox] = np.where(ekind[p_i[isbox]] == 2, hi - r[isbox], np.inf)
            mg = emargin[p_i]
            lb_e[n_i, p_i] = lb - mg
            ub_e[n_i, p_i] = ub - mg
    Ps = sa.size
    lb_s = np.full((N, Ps), np.inf); ub_s = np.full((N, Ps), np.inf)
    if Ps:
        s_sum = mhalf[sa] + mhalf[sb] + smargin
        n_i, p_i = _sphere_stage(C[:, sa] - C[:, sb], s_sum, (s_sum + band) ** 2, full, values, lb_s)
        if n_i.size:
            ia, ib = sa[p_i], sb[p_i]
            sd = segment_distance(A[n_i, ia], B[n_i, ia], A[n_i, ib], B[n_i, ib])
            dd = sd - mr[ia] - mr[ib] - smargin[p_i]
            lb_s[n_i, p_i] = np.where(sd > 1e-9, dd, -np.inf)
            ub_s[n_i, p_i] = np.where(skind[p_i] == 0, dd, np.inf)  # the rest: enclosed by capsules
    lb = np.concatenate([lb_e, lb_s], axis=1)
    ub = np.concatenate([ub_e, ub_s], axis=1)
    status = np.where((ub < -band).any(axis=1), 1, np.where((lb <= band).any(axis=1), 2, 0))
    return lb, ub, status


def region_distances(F, mf, ma, mb, mr, tool_k, region_bodies: dict, wbox, wp0, wp1, wr, wc, wR, wh) -> dict[str, np.ndarray]:
    """``kernels.geometry.region_distances`` in numpy: per user region (its world body indices in
    ``region_bodies``), the lower bound on the signed distance from the tool bodies ``tool_k`` to
    its bodies, (N,) each, m."""
    A, B = segments(F, mf[tool_k], ma[tool_k], mb[tool_k])  # (N, len(tool_k), 3): only the tool bodies are read
    out = {}
    for region, idx in region_bodies.items():
        best = np.full(F.shape[0], np.inf)
        for t, k in enumerate(tool_k):
            a, b, r = A[:, t], B[:, t], mr[k]
            for i in idx:
                if wbox[i]:
                    n = a.shape[0]
                    lo, _ = seg_box_bounds(a, b, np.broadcast_to(wc[i], (n, 3)), np.broadcast_to(wR[i], (n, 3, 3)),
                                           np.broadcast_to(wh[i], (n, 3)))
                    d = lo - r
                else:
                    d = segment_distance(a, b, np.broadcast_to(wp0[i], a.shape), np.broadcast_to(wp1[i], a.shape)) - r - wr[i]
                best = np.minimum(best, d)
        out[region] = best
    return out


def _sphere_stage(diff, radii_sum, thr2, full: bool, values: bool, lb) -> tuple[np.ndarray, np.ndarray]:
    """Stage 1 for env or self pairs: bounding-sphere lower bounds into ``lb`` (when ``values``) and
    the (state, pair) indices that need stage 2 (all of them with ``full``)."""
    d2 = np.einsum("npi,npi->np", diff, diff)
    if values:
        lb[:] = np.sqrt(d2) - radii_sum
    return np.nonzero(np.ones(d2.shape, bool) if full else d2 < thr2)


def seg_box_bounds(a, b, c, R, h) -> tuple[np.ndarray, np.ndarray]:
    """(lower, upper) bounds of the signed distance between segments ab and boxes (centre c, axes R, half h).

    Lower: the largest separating gap along the box's three axes (a valid bound for convex sets,
    also when penetrating). Upper: the signed point-to-box distance at both ends and at the segment
    point nearest the box centre.
    """
    la = np.einsum("nji,nj->ni", R, a - c)
    lb = np.einsum("nji,nj->ni", R, b - c)
    lo = np.minimum(la, lb)
    hi = np.maximum(la, lb)
    gap = np.maximum(lo - h, -h - hi).max(axis=1)
    d = lb - la
    dd = np.einsum("ij,ij->i", d, d)
    tm = np.clip(-np.einsum("ij,ij->i", la, d) / np.where(dd > 0, dd, 1.0), 0.0, 1.0)
    lm = la + d * tm[:, None]
    ub = np.minimum(np.minimum(_point_box(la, h), _point_box(lb, h)), _point_box(lm, h))
    return gap, ub


def _point_box(p, h) -> np.ndarray:
    q = np.abs(p) - h
    outside = np.linalg.norm(np.maximum(q, 0.0), axis=1)
    inside = np.minimum(q.max(axis=1), 0.0)
    return outside + inside

"""Brute-force NumPy versions of the SPH sums, written independently of the compiled loops.

O(N^2) in memory: for a few hundred particles only. The kernels are coded here
from their textbook formulas (not through shallowsim.sph.kernels) so the tests
check the compiled kernels as well as the pair loops.
"""
from __future__ import annotations

import math

import numpy as np


def kernel(kind: str, r: np.ndarray, l, dim: int, kappa: float = 2.0):
    """W(r, l) and dW/dr, from the formulas."""
    q = r / l
    if kind in ("gaussian", "gaussian_truncated"):
        tail = math.exp(-kappa ** 2) if kind == "gaussian" else 0.0
        if kind == "gaussian":
            norm = 1 / (math.sqrt(math.pi) * math.erf(kappa) - 2 * kappa * tail) if dim == 1 else \
                1 / (math.pi * (1 - (1 + kappa ** 2) * tail))
        else:
            norm = 1 / math.sqrt(math.pi) ** dim
        inside = q < kappa
        f = np.where(inside, np.exp(-q ** 2) - tail, 0.0)
        df = np.where(inside, -2 * q * np.exp(-q ** 2), 0.0)
    elif kind == "cubic_spline":
        norm = 2 / 3 if dim == 1 else 10 / (7 * math.pi)
        f = np.where(q < 1, 1 - 1.5 * q ** 2 + 0.75 * q ** 3, np.where(q < 2, 0.25 * (2 - q) ** 3, 0.0))
        df = np.where(q < 1, -3 * q + 2.25 * q ** 2, np.where(q < 2, -0.75 * (2 - q) ** 2, 0.0))
    elif kind == "wendland_c2":
        t = np.clip(1 - q / 2, 0, None)
        if dim == 1:
            norm, f, df = 5 / 8, t ** 3 * (1.5 * q + 1), -3 * q * t ** 2
        else:
            norm, f, df = 7 / (4 * math.pi), t ** 4 * (2 * q + 1), -5 * q * t ** 3
    elif kind == "wendland_c4":
        t = np.clip(1 - q / 2, 0, None)
        if dim == 1:
            norm, f, df = 3 / 4, t ** 5 * (1 + 2.5 * q + 2 * q ** 2), -3.5 * q * t ** 4 * (1 + 2 * q)
        else:
            norm, f, df = 9 / (4 * math.pi), t ** 6 * (1 + 3 * q + 35 / 12 * q ** 2), \
                -14 / 3 * q * t ** 5 * (1 + 2.5 * q)
    else:
        raise ValueError(kind)
    return norm * f / l ** dim, norm * df / l ** (dim + 1)


def density(pos, mass, smoothing, real, kind, dim, kappa=2.0):
    """h_i = sum_j m_j W(|x_i - x_j|, l_i) for the real particles."""
    r = np.linalg.norm(pos[real][:, None, :] - pos[None, :, :], axis=2)
    w, _ = kernel(kind, r, smoothing[real][:, None], dim, kappa)
    return w @ mass


def accelerations(pos, vel, mass, depth, smoothing, omega, bed, corr, grad_corr, real, *, kind, dim, g,
                  form, viscosity, alpha, beta, eps, correction, kappa=2.0, moment_fix=False,
                  jump_switch=0.0):
    """The momentum equation of SPEC §2 for the real particles, as in pairs.accelerations.

    moment_fix: the difference term (bed in the conservative form, eta in the balanced one) is taken
    out of the pair sums and multiplied by the inverse first moment B_i = sum_j V_j G_ij (x_j - x_i)^T
    (symmetric part, eigenvalues clipped at 0.05; in 1D its xx entry).
    jump_switch > 0: each pair's viscosity times min(1, |h_i - h_j| / (jump_switch (h_i + h_j) / 2)).
    """
    xi = pos[real][:, None, :]
    d = xi - pos[None, :, :]                       # x_i - x_j
    r2 = np.sum(d * d, axis=2)
    r = np.sqrt(r2)
    li = smoothing[real][:, None]
    lj = smoothing[None, :]
    wi, dwi = kernel(kind, r, li, dim, kappa)
    wj, dwj = kernel(kind, r, lj, dim, kappa)
    with np.errstate(divide="ignore", invalid="ignore"):
        e = np.where(r[..., None] > 0, d / r[..., None], 0.0)
    grad_i = dwi[..., None] * e
    grad_j = dwj[..., None] * e
    grad = 0.5 * (grad_i + grad_j)
    hi = depth[real][:, None]
    hj = depth[None, :]
    ci, cj = np.sqrt(g * hi), np.sqrt(g * hj)
    lbar = 0.5 * (li + lj)
    eps_abs = eps * lbar
    vr = np.sum((vel[real][:, None, :] - vel[None, :, :]) * d, axis=2)
    mu = lbar * vr / (r2 + eps_abs ** 2)
    if viscosity == "riemann":   # linear in the jump both ways, the quadratic term on approach only
        pi = -alpha * 0.5 * (ci + cj) * vr / np.sqrt(r2 + eps_abs ** 2) + np.where(vr < 0, beta * mu ** 2, 0.0)
    else:
        pi = np.where(vr < 0, -alpha * 0.5 * (ci + cj) * mu + beta * mu ** 2, 0.0)
    if jump_switch > 0:
        pi = pi * np.minimum(1.0, np.abs(hi - hj) / (jump_switch * 0.5 * (hi + hj)))
    if correction != "none":
        ci_corr = corr[real][:, None]
        cj_corr = corr[None, :]
        fac = cj_corr if form == "source" else 0.5 * (ci_corr + cj_corr)
        grad_c = grad * fac[..., None]
        if correction == "full":
            wbar = 0.5 * (wi + wj)
            if form == "source":
                grad_c = grad_c - wbar[..., None] * grad_corr[None, :, :]
            else:
                grad_c = grad_c + 0.5 * wbar[..., None] * (grad_corr[real][:, None, :] - grad_corr[None, :, :])
    else:
        grad_c = grad
    mj = mass[None, :]
    vj = mj / hj
    zi, zj = bed[real][:, None], bed[None, :]
    fixed = None
    if moment_fix and form != "source":
        q_i, q_j = (zi, zj) if form == "conservative" else (hi + zi, hj + zj)
        diff = g * vj * (q_j - q_i)
        diff[r2 == 0] = 0.0
        gc = np.where((r2 == 0)[..., None], 0.0, grad_c)
        p_sum = np.einsum("ij,ijk->ik", diff, gc)
        moment = -np.einsum("ij,ijk,ijl->ikl", vj * np.ones_like(diff), gc, d)   # sum V_j G (x_j - x_i)^T
        fixed = np.zeros_like(p_sum)
        for k in range(len(p_sum)):
            if dim == 1:
                fixed[k, 0] = p_sum[k, 0] / max(moment[k, 0, 0], 0.05)
            else:
                lam, vec = np.linalg.eigh(0.5 * (moment[k] + moment[k].T))
                fixed[k] = vec @ ((vec.T @ p_sum[k]) / np.maximum(lam, 0.05))
        zi, zj = np.zeros_like(zi), np.zeros_like(zj)          # the difference term is done
        if form == "balanced":
            hi, hj = np.zeros_like(hi), np.zeros_like(hj)
    if form == "conservative":
        visc = mj * pi / (0.5 * (depth[real][:, None] + depth[None, :])) + g * vj * (zj - zi)
        if correction == "none":
            p = g * mj * 0.5
            term = p[..., None] * (grad_i / omega[real][:, None, None] + grad_j / omega[None, :, None]) \
                + visc[..., None] * grad_c
        else:
            term = (g * mj + visc)[..., None] * grad_c
    elif form == "balanced":
        coef = g * vj * (hj + zj - hi - zi) + mj * pi / (0.5 * (depth[real][:, None] + depth[None, :]))
        term = coef[..., None] * grad_c
    else:
        coef = vj * (g * (hi + zi + hj + zj) + pi)
        term = coef[..., None] * grad_c
    term[r2 == 0] = 0.0
    out = -term.sum(axis=1)
    return out if fixed is None else out - fixed


def shepard(pos, mass, depth, smoothing, real, kind, dim, kappa=2.0):
    d = pos[real][:, None, :] - pos[None, :, :]
    r = np.linalg.norm(d, axis=2)
    w, dw = kernel(kind, r, smoothing[real][:, None], dim, kappa)
    v = mass / depth
    s = w @ v
    with np.errstate(divide="ignore", invalid="ignore"):
        e = np.where(r[..., None] > 0, d / r[..., None], 0.0)
    grad = np.einsum("ij,ijk->ik", dw * v[None, :], e)
    return 1 / s, -grad / s[:, None] ** 2


def wall_ghosts(domain, position, radius):
    """Wall ghosts by whole-array operations (the compiled sph.walls.ghosts' order): each wall's
    particles within radius mirrored across it, then at each convex corner between two walls the
    first wall's ghosts within radius of the second mirrored across that too; ghosts inside dropped."""
    edges = domain.edges()
    per_edge, out_p, out_r, out_s = [], [], [], []
    for k, (p0, p1, n) in enumerate(edges):
        if domain.edge_kinds[k] != "wall":
            per_edge.append(None)
            continue
        rel = position - p0
        dist = rel @ n
        length = np.linalg.norm(p1 - p0)
        along = rel @ ((p1 - p0) / length)
        sel = np.nonzero((dist >= 0) & (dist < radius) & (along >= 0) & (along <= length))[0]
        mirror = np.eye(2) - 2.0 * np.outer(n, n)
        gp = position[sel] - 2.0 * dist[sel, None] * n
        per_edge.append((gp, np.broadcast_to(mirror, (len(sel), 2, 2)), sel))
        out_p.append(gp), out_r.append(per_edge[-1][1]), out_s.append(sel)
    m = len(edges)
    for k in range(m):
        prev = (k - 1) % m
        if per_edge[prev] is None or per_edge[k] is None:
            continue
        t_prev, t_cur = edges[prev][1] - edges[prev][0], edges[k][1] - edges[k][0]
        if t_prev[0] * t_cur[1] - t_prev[1] * t_cur[0] <= 0:
            continue
        gp, mirror, src = per_edge[prev]
        p0, _, n = edges[k]
        dist = (gp - p0) @ n
        sel = (dist >= 0) & (dist < radius)
        out_p.append(gp[sel] - 2.0 * dist[sel, None] * n)
        out_r.append((np.eye(2) - 2.0 * np.outer(n, n)) @ mirror[sel])
        out_s.append(src[sel])
    if not out_p:
        return np.empty((0, 2)), np.empty((0, 2, 2)), np.empty(0, dtype=np.int64)
    gp, reflection, src = np.concatenate(out_p), np.concatenate(out_r), np.concatenate(out_s)
    outside = ~domain.contains(gp)
    return gp[outside], reflection[outside], src[outside]

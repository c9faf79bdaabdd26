"""The compiled force and gradient loops of the NVM (SPEC §3): pressure on the mass cells' vertices,
Rusanov viscosity through the Voronoi edges, limited least-squares gradients, the Green-theorem
gradient on the Voronoi cells."""
from __future__ import annotations

import math

import numpy as np
from ..compiled import njit, prange

from .geometry import INTERNAL


@njit(cache=True)
def vertex_forces(poly_owner, poly_vert, vert_index, vertices, eta, bed_at_vertex, g):
    """f_v = sum over the cells J around vertex v of (g/2)(eta_J - z(v))^2 dA_J/dv.

    Minus the derivative of the potential energy sum_J int_J g (eta_J^2 - z^2)/2 of cells
    with a flat free surface: zero for a lake at rest whatever the bed and the cell shapes,
    since the areas of the cells around a vertex sum to a constant.
    """
    out = np.zeros((vertices.shape[0], 2))
    for p in range(poly_owner.shape[0]):
        s, e = poly_vert[p], poly_vert[p + 1]
        eta_j = eta[poly_owner[p]]
        for k in range(s, e):
            kp = k - 1 if k > s else e - 1
            kn = k + 1 if k + 1 < e else s
            v, vp, vn = vert_index[k], vert_index[kp], vert_index[kn]
            h = max(eta_j - bed_at_vertex[v], 0.0)   # no pressure above the free surface
            p_v = 0.5 * g * h * h
            # dA/dv_k of a counter-clockwise polygon: half the perpendicular of v_next - v_prev
            out[v, 0] += p_v * 0.5 * (vertices[vn, 1] - vertices[vp, 1])
            out[v, 1] += p_v * 0.5 * (vertices[vp, 0] - vertices[vn, 0])
    return out


@njit(cache=True)
def _bisector_length(poly_start, poly_vert, x, y, label, i, j):
    """Length of the edges between node i's cell and node j's, over all of i's polygons."""
    total = 0.0
    for p in range(poly_start[i], poly_start[i + 1]):
        s, e = poly_vert[p], poly_vert[p + 1]
        for k in range(s, e):
            if label[k] == j:
                k1 = k + 1 if k + 1 < e else s
                total += np.sqrt((x[k1] - x[k]) ** 2 + (y[k1] - y[k]) ** 2)
    return total


@njit(cache=True, parallel=True)
def viscous_forces(poly_start, poly_vert, x, y, label, pos, vel, depth, g, alpha, alpha_expansion, eps,
                    grad, limited, edge_cap, switch=0.0):
    """Rusanov viscosity as an antisymmetric flux h_IJ Pi_IJ / 2 through each Voronoi edge (a force).

    With `limited`, where the nodes recede the jump (u_I - u_J).r (r = x_I - x_J) loses the part a
    linear field explains, minmod(r^T G_I r, r^T G_J r, jump) with G the limited velocity
    gradients: zero inside a rarefaction fan, the full jump at its kinks, never of the opposite
    sign (MUSCL-type). Where they approach (shocks) the full jump stays: limiting there too
    raised the overshoot behind the shock (README), unless `switch` (theta > 0): then an approaching
    pair's jump is the limited one blended with the full one by min(1, |h_I - h_J| / (theta min h)),
    full across a shock, limited in a smooth compression. The jump is symmetric in I and J, so the
    force stays antisymmetric.
    """
    n = poly_start.shape[0] - 1
    out = np.zeros((n, 2))
    eps2 = eps * eps
    for i in prange(n):
        ci = np.sqrt(g * depth[i])
        several = poly_start[i + 1] - poly_start[i] > 1
        for p in range(poly_start[i], poly_start[i + 1]):
            s, e = poly_vert[p], poly_vert[p + 1]
            for k in range(s, e):
                j = label[k]
                if j < 0:
                    continue
                k1 = k + 1 if k + 1 < e else s
                rx = pos[i, 0] - pos[j, 0]
                ry = pos[i, 1] - pos[j, 1]
                vr = (vel[i, 0] - vel[j, 0]) * rx + (vel[i, 1] - vel[j, 1]) * ry
                lam = 0.5 * (ci + np.sqrt(g * depth[j]))
                a = alpha if vr < 0.0 else alpha_expansion
                jump = vr
                if limited:   # r^T G r at both ends; selects, not branches, on the sign of vr (random in a flow)
                    gi = (rx * (grad[i, 0, 0] * rx + grad[i, 0, 1] * ry)
                          + ry * (grad[i, 1, 0] * rx + grad[i, 1, 1] * ry))
                    gj = (rx * (grad[j, 0, 0] * rx + grad[j, 0, 1] * ry)
                          + ry * (grad[j, 1, 0] * rx + grad[j, 1, 1] * ry))
                    # minmod of the two ends and the jump itself: a flat side (a shock) keeps it all
                    shrink = min(abs(gi), abs(gj), abs(vr)) if gi * gj > 0.0 and gi * vr > 0.0 else 0.0
                    reduced = vr - math.copysign(shrink, vr)
                    # approaching: the full jump, or with the switch the blend, full at a depth jump
                    full = min(1.0, abs(depth[i] - depth[j]) / (switch * min(depth[i], depth[j]) + 1e-300)) \
                        if switch > 0.0 else 1.0
                    weight = full if vr < 0.0 else 0.0
                    jump = weight * vr + (1.0 - weight) * reduced
                pi_ij = -a * lam * jump / np.sqrt(rx * rx + ry * ry + eps2)
                f = 0.25 * (depth[i] + depth[j]) * pi_ij
                # an edge reaching over dry land couples no more than edge_cap |r| of it: the whole
                # bisector, where a cell met several convex pieces of the domain and it is cut in parts
                edge = _bisector_length(poly_start, poly_vert, x, y, label, i, j) if several else \
                    np.sqrt((x[k1] - x[k]) ** 2 + (y[k1] - y[k]) ** 2)
                r = np.sqrt(rx * rx + ry * ry)
                if edge > edge_cap * r:
                    f *= edge_cap * r / edge
                # outward normal times length of the counter-clockwise edge: (dy, -dx)
                out[i, 0] -= f * (y[k1] - y[k])
                out[i, 1] -= f * (x[k] - x[k1])
    return out


@njit(cache=True, parallel=True)
def limited_gradients(poly_start, poly_vert, label, pos, values):
    """Least-squares gradients over the Voronoi neighbours (weights 1/r^2, exact for linear fields on
    any layout, walls included), each component scaled down (Barth-Jespersen) so that the
    reconstruction at the middle of every edge IJ stays within the range of I and its neighbours:
    no new extrema, hence no new oscillations."""
    n = poly_start.shape[0] - 1
    n_comp = values.shape[1]
    out = np.zeros((n, n_comp, 2))
    for i in prange(n):
        m00 = m01 = m11 = 0.0
        b = np.zeros((n_comp, 2))
        top = values[i].copy()
        bottom = values[i].copy()
        for p in range(poly_start[i], poly_start[i + 1]):
            for k in range(poly_vert[p], poly_vert[p + 1]):
                j = label[k]
                if j < 0:
                    continue
                dx, dy = pos[j, 0] - pos[i, 0], pos[j, 1] - pos[i, 1]
                w = 1.0 / (dx * dx + dy * dy)
                m00 += w * dx * dx
                m01 += w * dx * dy
                m11 += w * dy * dy
                for c in range(n_comp):
                    df = values[j, c] - values[i, c]
                    b[c, 0] += w * dx * df
                    b[c, 1] += w * dy * df
                    top[c] = max(top[c], values[j, c])
                    bottom[c] = min(bottom[c], values[j, c])
        det = m00 * m11 - m01 * m01
        if det <= 1e-12 * (m00 + m11) ** 2:   # neighbours in a line: no gradient
            continue
        for c in range(n_comp):
            gx = (m11 * b[c, 0] - m01 * b[c, 1]) / det
            gy = (m00 * b[c, 1] - m01 * b[c, 0]) / det
            phi = 1.0
            for p in range(poly_start[i], poly_start[i + 1]):
                for k in range(poly_vert[p], poly_vert[p + 1]):
                    j = label[k]
                    if j < 0:
                        continue
                    change = 0.5 * (gx * (pos[j, 0] - pos[i, 0]) + gy * (pos[j, 1] - pos[i, 1]))
                    if change > 0.0:
                        phi = min(phi, (top[c] - values[i, c]) / change)
                    elif change < 0.0:
                        phi = min(phi, (bottom[c] - values[i, c]) / change)
            out[i, c, 0] = phi * gx
            out[i, c, 1] = phi * gy
    return out


@njit(cache=True, parallel=True)
def green_gradient(poly_start, poly_vert, x, y, label, area, edge_value):
    n = poly_start.shape[0] - 1
    out = np.zeros((n, 2))
    for i in prange(n):
        for p in range(poly_start[i], poly_start[i + 1]):
            s, e = poly_vert[p], poly_vert[p + 1]
            for k in range(s, e):
                if label[k] == INTERNAL:
                    continue
                k1 = k + 1 if k + 1 < e else s
                out[i, 0] += edge_value[k] * (y[k1] - y[k])
                out[i, 1] += edge_value[k] * (x[k] - x[k1])
        out[i, 0] /= area[i]
        out[i, 1] /= area[i]
    return out


@njit(cache=True)
def edge_midpoints(poly_start, poly_vert, x, y):
    """Midpoint of the edge leaving every cell vertex, and the node owning it."""
    n_vert = x.shape[0]
    mids = np.empty((n_vert, 2))
    owner = np.empty(n_vert, dtype=np.int64)
    for i in range(poly_start.shape[0] - 1):
        for p in range(poly_start[i], poly_start[i + 1]):
            s, e = poly_vert[p], poly_vert[p + 1]
            for k in range(s, e):
                k1 = k + 1 if k + 1 < e else s
                mids[k, 0] = 0.5 * (x[k] + x[k1])
                mids[k, 1] = 0.5 * (y[k] + y[k1])
                owner[k] = i
    return mids, owner


@njit(cache=True)
def vertex_relaxation(poly_owner, poly_vert, vert_index, vertices, pos, eta, grad_eta, bed_at_vertex, depth, g,
                      rate, spacing):
    """Velocity of every mass-cell vertex, rate f~_v / (c_v h_v): f~_v is vertex_forces with each cell's
    free surface reconstructed at v, eta_J + G_J.(v - x_J) (G_J limited), instead of its flat eta_J.

    The cells' reconstructions agree at v where eta is linear, and all are flat for a lake at rest: f~
    is then zero. Where they disagree (the odd-even depth mode, which the nodes' forces, a two-cell-wide
    central difference, do not see; the step of a sharp dam) the vertices move towards the lower
    pressure, carrying depth from the deeper cell to the shallower one: a limited mass diffusion.
    h_v, c_v: the mean depth of the cells around v and its wave speed; rate (1 / length) is a factor
    over the spacing: a depth jump dh across an edge moves it at ~ factor c dh / h (Rusanov's mass
    flux for a factor of about 1/2), its speed capped at 0.1 factor c_v.
    """
    n_vertices = vertices.shape[0]
    out = np.zeros((n_vertices, 2))
    h_sum = np.zeros(n_vertices)
    count = np.zeros(n_vertices)
    for p in range(poly_owner.shape[0]):
        s, e = poly_vert[p], poly_vert[p + 1]
        j = poly_owner[p]
        for k in range(s, e):
            kp = k - 1 if k > s else e - 1
            kn = k + 1 if k + 1 < e else s
            v, vp, vn = vert_index[k], vert_index[kp], vert_index[kn]
            eta_v = (eta[j] + grad_eta[j, 0] * (vertices[v, 0] - pos[j, 0])
                     + grad_eta[j, 1] * (vertices[v, 1] - pos[j, 1]))
            h = max(eta_v - bed_at_vertex[v], 0.0)
            p_v = 0.5 * g * h * h
            out[v, 0] += p_v * 0.5 * (vertices[vn, 1] - vertices[vp, 1])
            out[v, 1] += p_v * 0.5 * (vertices[vp, 0] - vertices[vn, 0])
            h_sum[v] += depth[j]
            count[v] += 1.0
    for v in range(n_vertices):
        h = h_sum[v] / count[v] if count[v] > 0.0 else 0.0
        if h <= 0.0:
            out[v, 0] = out[v, 1] = 0.0
            continue
        c = np.sqrt(g * h)
        scale = rate / (c * h)
        # at most 0.1 c per unit of rate * spacing: a strong jump (a 10:1 dam) would else move a
        # vertex by a large part of a cell in one step and tangle or drain the cells
        speed = scale * np.sqrt(out[v, 0] ** 2 + out[v, 1] ** 2)
        cap = 0.1 * c * rate * spacing
        if speed > cap:
            scale *= cap / speed
        out[v, 0] *= scale
        out[v, 1] *= scale
    return out

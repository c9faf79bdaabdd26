"""Compiled particle-pair loops of the SPH method (SPEC §2).

All arrays are in bucket-sorted order (see neighbours.py) and hold the real
particles and their wall ghosts. Each loop runs over the real particles i and
their CSR neighbour list (offsets, nbr), which holds every j within a margin of
the supports, self included; the kernel itself cuts at the exact support. A gathering
loop writes nothing but entry i, so it parallelises with prange; `accelerations` takes
each pair once and writes both ends, by bands of rows (see its docstring).

Kernel arguments, always in this order: dim, kind, support (in units of l),
shift (see kernels.shift), norm.
"""
from __future__ import annotations

import functools
import math

import numpy as np
from ..compiled import njit, prange

from .kernels import kernel_f_qdf, kernel_q2

# momentum forms
CONSERVATIVE = 0   # a_i = -sum m_j (g + Pi/h_ij) grad W_ij (grad-h form with variable l)
BALANCED = 1       # a_i = -sum V_j g (eta_j - eta_i) grad W_ij - viscosity: exact lake at rest
SOURCE = 2         # the source's (5.38)/(5.39): -sum V_j (g (eta_i + eta_j) + Pi) grad W_ij
# artificial viscosity
RIEMANN = 0        # (5.40), acts whether particles approach or recede
MONAGHAN = 1       # (5.16), only when approaching
# kernel correction
NO_CORRECTION = 0
PARTIAL = 1        # grad W multiplied by the Shepard factor C
FULL = 2           # grad (C W), with grad C


@njit(cache=True, inline="always")
def ipow(x, k):
    """x**k for the small integer exponents used here, by multiplication."""
    out = x
    for _ in range(k - 1):
        out *= x
    return out


@njit(cache=True, fastmath={"reassoc", "contract"})
def _gather_sums(count, r2s, masses, inv_l2, dim, kind, support, shift):
    """sum_j m_j f(q_ij) and sum_j m_j (dim f + q f') with q = r_ij / l, over a particle's first `count`
    squared distances and masses (gathered once, reused by every Newton step). Branch-free kernel and
    reassociated sums: the loop vectorises (2x faster; the sums' order, not their terms, changes);
    fused multiply-adds take another 10 % (1.88 -> 1.69 ns a term, Wendland C4)."""
    s_f = 0.0
    s_dl = 0.0
    for k in range(count):
        f, q_df = kernel_f_qdf(kind, r2s[k] * inv_l2, dim, support, shift)
        s_f += masses[k] * f
        s_dl += masses[k] * (dim * f + q_df)
    return s_f, s_dl


DENSITY_CHUNK = 256   # particles per parallel task in `density` (each has its own scratch arrays)


@njit(cache=True, parallel=True)
def density(pos, mass, nominal, smoothing, is_real, offsets, nbr, dim, kind, support, shift, norm,
            variable, ratio, l_cap, depth, omega):
    """Depth by summation (5.19), gathering with each particle's own smoothing length.

    With `variable`, l_i = ratio * (mu_i / h_i)^(1/dim) is solved with h_i by a
    safeguarded Newton iteration started from the previous l_i, and omega_i is the
    grad-h factor 1 + l_i / (dim h_i) sum_j m_j dW_ij/dl. mu_i is the particle's
    nominal volume (its mass, unless the masses were fitted; see solver._fit_masses),
    so l follows the particle spacing. l_i stays below l_cap[i],
    the length the neighbour list was built for; returns how many particles sit at
    their cap, so the caller can rebuild the list with room and redo.
    """
    n = pos.shape[0]
    longest = 0
    for i in range(n):
        longest = max(longest, offsets[i + 1] - offsets[i])
    n_chunks = (n + DENSITY_CHUNK - 1) // DENSITY_CHUNK
    capped_in = np.zeros(n_chunks, dtype=np.int64)
    for chunk in prange(n_chunks):
        r2s = np.empty(longest)
        masses = np.empty(longest)
        for i in range(chunk * DENSITY_CHUNK, min((chunk + 1) * DENSITY_CHUNK, n)):
            if not is_real[i]:
                continue
            xi, yi = pos[i, 0], pos[i, 1]
            count = offsets[i + 1] - offsets[i]
            for k in range(count):
                j = nbr[offsets[i] + k]
                dx = xi - pos[j, 0]
                dy = yi - pos[j, 1]
                r2s[k] = dx * dx + dy * dy
                masses[k] = mass[j]
            l = smoothing[i]
            s_f, s_dl = _gather_sums(count, r2s, masses, 1.0 / (l * l), dim, kind, support, shift)
            if variable:
                cap = l_cap[i]
                for _ in range(50):
                    ld = ipow(l, dim)
                    h = norm * s_f / ld
                    target = nominal[i] * ipow(ratio / l, dim)
                    slope = -norm * s_dl / (ld * l) + dim * target / l   # d(h - target)/dl
                    if slope > 0:
                        l_new = l - (h - target) / slope
                    else:  # fixed-point step where Newton has no descent direction
                        l_new = ratio * (nominal[i] / h) ** (1.0 / dim)
                    l_new = min(max(l_new, 0.7 * l), 1.4 * l, cap)
                    if abs(l_new - l) <= 1e-9 * l:
                        # converged: h at l_new by its slope at l (error ~ h (dl / l)^2 < 1e-18 h) instead of
                        # summing again, which was half the pass (most particles get there in one step). The
                        # grad-h factor keeps the sums at l: 1e-9 bounds its error (at 1e-7 the dry channel's
                        # cross-channel deviation rose from 3e-4 to 6e-3; it is 4e-9 now)
                        h += -norm * s_dl / (ld * l) * (l_new - l)
                        l = l_new
                        s_f = h * ipow(l, dim) / norm
                        break
                    l = l_new
                    s_f, s_dl = _gather_sums(count, r2s, masses, 1.0 / (l * l), dim, kind, support, shift)
                    if l == cap:
                        break
                if l >= cap:
                    capped_in[chunk] += 1
                smoothing[i] = l
            ld = ipow(l, dim)
            h = norm * s_f / ld
            depth[i] = h
            omega[i] = 1.0 - norm * s_dl / (ld * dim * h) if variable else 1.0
    return int(np.sum(capped_in))


@njit(cache=True, parallel=True)
def shepard(pos, mass, depth, smoothing, is_real, offsets, nbr, dim, kind, support, shift, norm,
            corr, grad_corr):
    """Shepard factor C_i = 1 / sum_j V_j W_ij and its gradient grad C_i = -C_i^2 sum_j V_j grad W_ij."""
    n = pos.shape[0]
    for i in prange(n):
        if not is_real[i]:
            continue
        xi, yi = pos[i, 0], pos[i, 1]
        l = smoothing[i]
        inv_l2 = 1.0 / (l * l)
        s = 0.0
        gx_sum = 0.0
        gy_sum = 0.0
        for k in range(offsets[i], offsets[i + 1]):
            j = nbr[k]
            dx = xi - pos[j, 0]
            dy = yi - pos[j, 1]
            f, g_q = kernel_q2(kind, (dx * dx + dy * dy) * inv_l2, dim, support, shift)
            v = mass[j] / depth[j]
            s += v * f
            gx_sum += v * g_q * dx
            gy_sum += v * g_q * dy
        s *= norm / ipow(l, dim)
        gnorm = norm / ipow(l, dim + 2)
        corr[i] = 1.0 / s
        grad_corr[i, 0] = -gx_sum * gnorm / (s * s)
        grad_corr[i, 1] = -gy_sum * gnorm / (s * s)


# The particle table: one row per particle (real or ghost) with everything a pair reads of it, so a
# neighbour costs two cache lines instead of one line in each of 13 arrays (array of structs). Columns:
X, Y, U, V, L, INV_L2, GNORM, CELERITY, MASS, DEPTH, BED, AREA, INV_OMEGA, CORR, GRAD_CX, GRAD_CY = range(16)
TABLE_WIDTH = 16


@njit(cache=True, parallel=True, error_model="numpy")
def particle_table(pos, vel, mass, depth, smoothing, omega, bed, corr, grad_corr, dim, norm, g):
    """The (n, TABLE_WIDTH) table of the pair loop: position, velocity, l, 1 / l^2, the gradient's
    norm / l^(dim + 2), sqrt(g h), mass, depth, bed, volume m / h, 1 / omega, Shepard C and grad C.
    Divisions by zero give inf as NumPy's did (the run's checks then report it), not an exception."""
    n = pos.shape[0]
    table = np.empty((n, TABLE_WIDTH))
    for i in prange(n):
        l = smoothing[i]
        table[i, X] = pos[i, 0]
        table[i, Y] = pos[i, 1]
        table[i, U] = vel[i, 0]
        table[i, V] = vel[i, 1]
        table[i, L] = l
        table[i, INV_L2] = 1.0 / (l * l)
        table[i, GNORM] = norm / ipow(l, dim + 2)
        table[i, CELERITY] = math.sqrt(g * depth[i])
        table[i, MASS] = mass[i]
        table[i, DEPTH] = depth[i]
        table[i, BED] = bed[i]
        table[i, AREA] = mass[i] / depth[i]
        table[i, INV_OMEGA] = 1.0 / omega[i]
        table[i, CORR] = corr[i]
        table[i, GRAD_CX] = grad_corr[i, 0]
        table[i, GRAD_CY] = grad_corr[i, 1]
    return table


@njit(cache=True, inline="always")
def _one_side(p, i, j, dx, dy, grad, wbar, pi_ij, viscous, pressure, g, form, correction, moment_fix):
    """Particle i's terms from its neighbour j (dx, dy = x_i - x_j; p the particle table), as
    (5.38)-(5.39) and SPEC §2 write them: what i's acceleration loses, and with moment_fix the
    difference term's sum and first moment. A pair calls it once per side, so the kernel (the costly
    part) is evaluated once per pair; `viscous` = 2 Pi_ij / (h_i + h_j) and `pressure` =
    g (grad_i / omega_i + grad_j / omega_j) / 2 are the pair's, the same on both sides."""
    # kernel gradient vector G used by the sums; the corrected one keeps i <-> j
    # antisymmetry in the conservative forms and follows (5.39) literally in the source form
    gxv = grad * dx
    gyv = grad * dy
    if correction != NO_CORRECTION:
        cfac = p[j, CORR] if form == SOURCE else 0.5 * (p[i, CORR] + p[j, CORR])
        gxv *= cfac
        gyv *= cfac
        if correction == FULL:
            if form == SOURCE:
                gxv -= wbar * p[j, GRAD_CX]
                gyv -= wbar * p[j, GRAD_CY]
            else:
                gxv += 0.5 * wbar * (p[i, GRAD_CX] - p[j, GRAD_CX])
                gyv += 0.5 * wbar * (p[i, GRAD_CY] - p[j, GRAD_CY])
    lose_x = 0.0
    lose_y = 0.0
    px = 0.0
    py = 0.0
    bxx = 0.0
    bxy = 0.0
    byx = 0.0
    byy = 0.0
    coef = 0.0
    mj = p[j, MASS]
    if form != SOURCE:
        # the difference term: bed (conservative) or free surface (balanced), g V_j (q_j - q_i)
        zi = p[i, BED]
        area_j = p[j, AREA]
        if form == CONSERVATIVE:
            diff = g * area_j * (p[j, BED] - zi)
        else:
            diff = g * area_j * (p[j, DEPTH] + p[j, BED] - (p[i, DEPTH] + zi))
        coef = mj * viscous
        if moment_fix:
            px = diff * gxv
            py = diff * gyv
            bxx = area_j * gxv * dx
            bxy = area_j * gxv * dy
            byx = area_j * gyv * dx
            byy = area_j * gyv * dy
        else:
            coef += diff
    if form == CONSERVATIVE:
        # viscous and bed terms on the symmetrised gradient; bed by the SPH difference form
        if correction == NO_CORRECTION:
            lose_x = mj * pressure * dx + coef * gxv
            lose_y = mj * pressure * dy + coef * gyv
        else:
            coef += g * mj
            lose_x = coef * gxv
            lose_y = coef * gyv
    elif form == BALANCED:
        lose_x = coef * gxv
        lose_y = coef * gyv
    else:
        coef = p[j, AREA] * (g * (p[i, DEPTH] + p[i, BED] + p[j, DEPTH] + p[j, BED]) + pi_ij)
        lose_x = coef * gxv
        lose_y = coef * gyv
    return lose_x, lose_y, px, py, bxx, bxy, byx, byy


def accelerations(pos, vel, mass, depth, smoothing, omega, bed, corr, grad_corr, is_real, offsets, nbr, bands,
                  dim, kind, support, shift, norm, g, form, viscosity, alpha, beta, eps_rel,
                  correction, moment_fix, reconstruct, vel_grad, acc, jump_switch=0.0, specialise=None):
    """Momentum equation: free-surface (pressure) term and artificial viscosity, per form (SPEC §2).

    Kernel gradients are grad_i W(r, l) = G(l) (x_i - x_j) with G = norm (f'/q) / l^(dim+2).

    Each pair of real particles is evaluated once (from the lower sorted index) and both sides get
    their terms; a pair with a ghost only from the real side. The sorted order runs by rows of grid
    cells and `bands` (see neighbours.row_bands) cuts it into bands at least as tall as any
    neighbour's reach, so a pair's other particle lies in the same band or the next: the even bands
    run in parallel, then the odd ones, and no two threads write the same particle.

    With `reconstruct` (MUSCL-type), the viscosity acts on the velocity jump between the two
    particles less what their velocity gradients (`vel_grad`, see velocity_gradient) explain:
    the jump (u_i - u_j).r, r = x_i - x_j, loses minmod(r^T G_i r, r^T G_j r, jump), so a linear
    velocity field (smooth compression or expansion) feels none, a shock (one side flat) all of
    it, and the jump never changes sign. The jump is symmetric in i and j: momentum is conserved.

    With `jump_switch` > 0, the viscosity of a pair is scaled by _jump_factor (its relative depth
    jump over `jump_switch`, at most 1): full at a shock, which steepens to particle scale, and
    weak on the gentle slopes of small waves, which it only smeared (the cylinder's 1 % front).

    With `moment_fix`, the difference term P_i = sum_j V_j (q_j - q_i) G_ij (q = eta in the
    balanced form, the bed z in the conservative one) is replaced by B_i^-1 P_i, B_i =
    sum_j V_j G_ij (x_j - x_i)^T the kernel's first moment, so the gradient is exact for a
    linear q wherever B_i is invertible. In a full neighbourhood B_i ~ I; at a dry front
    (neighbours on one side only, spread over a fraction of the support) it falls to ~0.2
    and the plain sum misses most of the bed slope: a front ran up a 1/20 beach past 3 m
    where the exact one stops at 2 m. A lake at rest stays exact (eta_j - eta_i = 0). The
    eigenvalues of B_i are kept >= MOMENT_MIN so a degenerate neighbourhood cannot amplify noise.

    With `specialise` (by default when there are more than SPECIALISE_ABOVE particles), the loop is
    compiled for this configuration (`specialised_loop`), otherwise the generic one takes the flags as
    arguments: the same code.
    """
    fix = bool(moment_fix and form != SOURCE)
    switched = jump_switch > 0.0
    if specialise is None:
        specialise = pos.shape[0] > SPECIALISE_ABOVE
    table = particle_table(pos, vel, mass, depth, smoothing, omega, bed, corr, grad_corr, int(dim), norm, g)
    if specialise:
        loop = specialised_loop(int(dim), int(kind), int(form), int(viscosity), int(correction), fix,
                                bool(reconstruct), switched)
        loop(table, is_real, offsets, nbr, bands, support, shift, norm, g, alpha, beta, eps_rel, vel_grad, acc,
             jump_switch)
    else:
        _generic_loop(table, is_real, offsets, nbr, bands, support, shift, norm, g, alpha, beta, eps_rel, vel_grad,
                      acc, jump_switch, int(dim), int(kind), int(form), int(viscosity), int(correction), fix,
                      bool(reconstruct), switched)


# particles above which `accelerations` compiles its loop for the configuration: the flags as constants
# fold the loop's branches (90 -> 52 ms a step at 1e5 particles, one thread), for a compile of about 4 s
# per configuration, once per machine (cached); below, the generic loop (one compile, 14 s) is used
SPECIALISE_ABOVE = 8000


@functools.lru_cache(maxsize=None)
def specialised_loop(dim, kind, form, viscosity, correction, fix, reconstruct, switched):
    """`_pair_loop` compiled with these flags as constants (closure variables; numba's disk cache keys
    on their values)."""

    @njit(cache=True, parallel=True)
    def loop(table, is_real, offsets, nbr, bands, support, shift, norm, g, alpha, beta, eps_rel, vel_grad, acc,
             jump_switch):
        _pair_loop(table, is_real, offsets, nbr, bands, vel_grad, acc,
                   (support, shift, norm, g, alpha, beta, eps_rel, jump_switch),
                   dim, kind, form, viscosity, correction, fix, reconstruct, switched)

    return loop


@njit(cache=True, parallel=True)
def _generic_loop(table, is_real, offsets, nbr, bands, support, shift, norm, g, alpha, beta, eps_rel, vel_grad, acc,
                  jump_switch, dim, kind, form, viscosity, correction, fix, reconstruct, switched):
    _pair_loop(table, is_real, offsets, nbr, bands, vel_grad, acc,
               (support, shift, norm, g, alpha, beta, eps_rel, jump_switch),
               dim, kind, form, viscosity, correction, fix, reconstruct, switched)


@njit(cache=True, inline="always")
def _pair_loop(p, is_real, offsets, nbr, bands, vel_grad, acc, numbers,
               dim, kind, form, viscosity, correction, fix, reconstruct, switched):
    """The body of `accelerations`, inlined into its generic and specialised loops, on the particle
    table `p` (the scalars come as one tuple: numba's inliner takes at most 30 arguments)."""
    support, shift, norm, g, alpha, beta, eps_rel, jump_switch = numbers
    n = p.shape[0]
    eps_rel2 = 0.25 * eps_rel * eps_rel
    # moment_fix: per particle the difference term's sum (px, py) and the first moment B (bxx bxy byx byy)
    moments = np.zeros((n if fix else 1, 6))
    acc[:] = 0.0
    n_bands = bands.shape[0] - 1
    for colour in range(2):
        for half in prange((n_bands - colour + 1) // 2):
            band = 2 * half + colour
            for i in range(bands[band], bands[band + 1]):
                if not is_real[i]:
                    continue
                xi, yi = p[i, X], p[i, Y]
                ui, vi = p[i, U], p[i, V]
                li = p[i, L]
                inv_l2_i = p[i, INV_L2]
                gnorm_i = p[i, GNORM]
                ci = p[i, CELERITY]
                hi = p[i, DEPTH]
                inv_omega_i = p[i, INV_OMEGA]
                ax = 0.0
                ay = 0.0
                px = 0.0
                py = 0.0
                bxx = 0.0
                bxy = 0.0
                byx = 0.0
                byy = 0.0
                for k in range(offsets[i], offsets[i + 1]):
                    j = nbr[k]
                    both = is_real[j]
                    if both and j <= i:   # a pair of real particles: taken once, from its lower index
                        continue
                    dx = xi - p[j, X]
                    dy = yi - p[j, Y]
                    r2 = dx * dx + dy * dy
                    if r2 == 0.0:
                        continue
                    lj = p[j, L]
                    fi, gqi = kernel_q2(kind, r2 * inv_l2_i, dim, support, shift)
                    if lj == li:
                        fj, gqj, gnorm_j = fi, gqi, gnorm_i
                    else:
                        fj, gqj = kernel_q2(kind, r2 * p[j, INV_L2], dim, support, shift)
                        gnorm_j = p[j, GNORM]
                    grad_i = gnorm_i * gqi        # grad_i W(r, l_i) = grad_i * (dx, dy)
                    grad_j = gnorm_j * gqj
                    if grad_i == 0.0 and grad_j == 0.0:
                        continue
                    grad = 0.5 * (grad_i + grad_j)  # symmetrised kernel gradient
                    lsum = li + lj
                    vr = (ui - p[j, U]) * dx + (vi - p[j, V]) * dy
                    if reconstruct:
                        vr = _reconstructed_jump(vr, dx, dy, vel_grad, i, j)
                    if viscosity == RIEMANN:
                        pi_ij = -alpha * 0.5 * (ci + p[j, CELERITY]) * vr / math.sqrt(r2 + eps_rel2 * lsum * lsum)
                        if vr < 0.0 and beta > 0.0:   # Monaghan's quadratic term keeps approaching pairs apart
                            mu = 0.5 * lsum * vr / (r2 + eps_rel2 * lsum * lsum)
                            pi_ij += beta * mu * mu
                    else:   # only approaching pairs (vr < 0); branch-free, as half the pairs of a flow recede
                        mu = 0.5 * lsum * min(vr, 0.0) / (r2 + eps_rel2 * lsum * lsum)
                        pi_ij = -alpha * 0.5 * (ci + p[j, CELERITY]) * mu + beta * mu * mu
                    if switched:
                        pi_ij *= _jump_factor(hi, p[j, DEPTH], jump_switch)
                    wbar = 0.0
                    if correction == FULL:   # the mean kernel value: norm / l^dim = GNORM l^2
                        wbar = 0.5 * (fi * gnorm_i * li * li + fj * gnorm_j * lj * lj)
                    viscous = 0.0
                    if form != SOURCE:
                        viscous = 2.0 * pi_ij / (hi + p[j, DEPTH])
                    pressure = 0.0
                    if form == CONSERVATIVE and correction == NO_CORRECTION:
                        pressure = 0.5 * g * (grad_i * inv_omega_i + grad_j * p[j, INV_OMEGA])
                    tx, ty, tpx, tpy, txx, txy, tyx, tyy = _one_side(
                        p, i, j, dx, dy, grad, wbar, pi_ij, viscous, pressure, g, form, correction, fix)
                    ax -= tx
                    ay -= ty
                    if fix:
                        px += tpx
                        py += tpy
                        bxx -= txx
                        bxy -= txy
                        byx -= tyx
                        byy -= tyy
                    if both:
                        tx, ty, tpx, tpy, txx, txy, tyx, tyy = _one_side(
                            p, j, i, -dx, -dy, grad, wbar, pi_ij, viscous, pressure, g, form, correction, fix)
                        acc[j, 0] -= tx
                        acc[j, 1] -= ty
                        if fix:
                            moments[j, 0] += tpx
                            moments[j, 1] += tpy
                            moments[j, 2] -= txx
                            moments[j, 3] -= txy
                            moments[j, 4] -= tyx
                            moments[j, 5] -= tyy
                acc[i, 0] += ax
                acc[i, 1] += ay
                if fix:
                    moments[i, 0] += px
                    moments[i, 1] += py
                    moments[i, 2] += bxx
                    moments[i, 3] += bxy
                    moments[i, 4] += byx
                    moments[i, 5] += byy
    if fix:
        for i in prange(n):
            if is_real[i]:
                cx, cy = _moment_solve(dim, moments[i, 2], moments[i, 3], moments[i, 4], moments[i, 5],
                                       moments[i, 0], moments[i, 1])
                acc[i, 0] -= cx
                acc[i, 1] -= cy


@njit(cache=True, inline="always")
def _jump_factor(hi, hj, threshold):
    """min(1, |h_i - h_j| / (threshold h_ij)), h_ij the pair's mean depth: symmetric in i and j."""
    return min(1.0, 2.0 * abs(hi - hj) / (threshold * (hi + hj)))


@njit(cache=True, inline="always")
def _reconstructed_jump(jump, dx, dy, vel_grad, i, j):
    """The velocity jump along r = (dx, dy) less the part both ends' gradients explain (minmod)."""
    gi = dx * (vel_grad[i, 0, 0] * dx + vel_grad[i, 0, 1] * dy) + dy * (vel_grad[i, 1, 0] * dx + vel_grad[i, 1, 1] * dy)
    gj = dx * (vel_grad[j, 0, 0] * dx + vel_grad[j, 0, 1] * dy) + dy * (vel_grad[j, 1, 0] * dx + vel_grad[j, 1, 1] * dy)
    if gi * gj > 0.0 and gi * jump > 0.0:
        return jump - math.copysign(min(abs(gi), abs(gj), abs(jump)), jump)
    return jump


@njit(cache=True, parallel=True)
def velocity_gradient(pos, vel, mass, depth, smoothing, is_real, offsets, nbr, dim, kind, support, shift, norm,
                      limit, out):
    """Velocity gradients out[i, a, b] = d u_a / d x_b of the real particles, exact for a linear field.

    With grad_i W_ij = w_ij d_ij (d = x_j - x_i, w > 0), G_i = S_i M_i^-1 where
    S_i = sum_j V_j w_ij (u_j - u_i) d_ij^T and M_i = sum_j V_j w_ij d_ij d_ij^T (symmetric; ~I in a
    full neighbourhood), M's eigenvalues kept >= MOMENT_MIN as in the difference terms. With `limit`,
    Barth-Jespersen limited (see _barth_jespersen).
    """
    n = pos.shape[0]
    for i in prange(n):
        if not is_real[i]:
            continue
        xi, yi = pos[i, 0], pos[i, 1]
        ui, vi = vel[i, 0], vel[i, 1]
        l = smoothing[i]
        inv_l2 = 1.0 / (l * l)
        gnorm = norm / ipow(l, dim + 2)
        sxx = 0.0
        sxy = 0.0
        syx = 0.0
        syy = 0.0
        mxx = 0.0
        mxy = 0.0
        myy = 0.0
        for k in range(offsets[i], offsets[i + 1]):
            j = nbr[k]
            dx = pos[j, 0] - xi
            dy = pos[j, 1] - yi
            r2 = dx * dx + dy * dy
            if r2 == 0.0:
                continue
            _, gq = kernel_q2(kind, r2 * inv_l2, dim, support, shift)
            w = -gnorm * gq * mass[j] / depth[j]
            du = vel[j, 0] - ui
            dv = vel[j, 1] - vi
            sxx += w * du * dx
            sxy += w * du * dy
            syx += w * dv * dx
            syy += w * dv * dy
            mxx += w * dx * dx
            mxy += w * dx * dy
            myy += w * dy * dy
        if dim == 1:
            out[i, 0, 0] = sxx / max(mxx, MOMENT_MIN)
            out[i, 0, 1] = 0.0
            out[i, 1, 0] = 0.0
            out[i, 1, 1] = 0.0
            continue
        # rows of S times M^-1, M's eigenvalues floored (as _moment_solve does for B)
        out[i, 0, 0], out[i, 0, 1] = _moment_solve(2, mxx, mxy, mxy, myy, sxx, sxy)
        out[i, 1, 0], out[i, 1, 1] = _moment_solve(2, mxx, mxy, mxy, myy, syx, syy)
    if limit:
        _barth_jespersen(pos, vel, smoothing, is_real, offsets, nbr, dim, support, out)


@njit(cache=True, parallel=True)
def _barth_jespersen(pos, vel, smoothing, is_real, offsets, nbr, dim, support, grad):
    """Scale each velocity component's gradient so that its reconstruction half-way to every neighbour
    stays within the range of the particle's and its neighbours' values: the kernel-averaged gradient
    is smooth across a particle-scale oscillation, so without this the jump minus it left the wiggles
    behind a shock undamped; at an extremum the gradient drops to 0 and the viscosity acts in full."""
    n = pos.shape[0]
    for i in prange(n):
        if not is_real[i]:
            continue
        xi, yi = pos[i, 0], pos[i, 1]
        reach2 = (support * smoothing[i]) ** 2
        for a in range(dim):
            qi = vel[i, a]
            top = qi
            bottom = qi
            for k in range(offsets[i], offsets[i + 1]):
                j = nbr[k]
                dx = pos[j, 0] - xi
                dy = pos[j, 1] - yi
                if dx * dx + dy * dy < reach2:
                    top = max(top, vel[j, a])
                    bottom = min(bottom, vel[j, a])
            factor = 1.0
            for k in range(offsets[i], offsets[i + 1]):
                j = nbr[k]
                dx = pos[j, 0] - xi
                dy = pos[j, 1] - yi
                if dx * dx + dy * dy >= reach2:
                    continue
                change = 0.5 * (grad[i, a, 0] * dx + grad[i, a, 1] * dy)
                if change > 0.0:
                    factor = min(factor, (top - qi) / change)
                elif change < 0.0:
                    factor = min(factor, (bottom - qi) / change)
            grad[i, a, 0] *= factor
            grad[i, a, 1] *= factor


MOMENT_MIN = 0.05   # smallest eigenvalue of the first moment B used by moment_fix (at most 20x amplification)


@njit(cache=True, inline="always")
def _moment_solve(dim, bxx, bxy, byx, byy, px, py):
    """B^-1 p with the (symmetrised) first moment B's eigenvalues kept >= MOMENT_MIN."""
    if dim == 1:
        return px / max(bxx, MOMENT_MIN), 0.0
    a = bxx
    b = 0.5 * (bxy + byx)
    c = byy
    mean = 0.5 * (a + c)
    rad = math.sqrt(0.25 * (a - c) * (a - c) + b * b)
    l1 = max(mean + rad, MOMENT_MIN)
    l2 = max(mean - rad, MOMENT_MIN)
    # eigenvector of the larger eigenvalue
    if rad == 0.0:
        ex, ey = 1.0, 0.0
    elif a >= c:
        ex, ey = a - mean + rad, b
    else:
        ex, ey = b, c - mean + rad
    norm_e = math.sqrt(ex * ex + ey * ey)
    ex /= norm_e
    ey /= norm_e
    p1 = (px * ex + py * ey) / l1           # components along (ex, ey) and (-ey, ex)
    p2 = (-px * ey + py * ex) / l2
    return p1 * ex - p2 * ey, p1 * ey + p2 * ex


@njit(cache=True, parallel=True)
def sample_values(points, pos, mass, depth, smoothing, values, offsets, nbr, dim, kind, support, shift, norm, out):
    """Shepard interpolation of per-particle values (N, K) at arbitrary points (depth, velocity).

    f(p) = sum_j V_j f_j W(p - x_j, l_j) / sum_j V_j W(p - x_j, l_j), V_j = m_j / h_j: exact for a
    uniform field and free of the spikes that the raw scatter sum sum_j m_j W shows where neighbouring
    smoothing lengths differ. Zero where no particle reaches (dry).
    """
    for p in prange(points.shape[0]):
        px, py = points[p, 0], points[p, 1]
        den = 0.0
        for c in range(values.shape[1]):
            out[p, c] = 0.0
        for k in range(offsets[p], offsets[p + 1]):
            j = nbr[k]
            dx = px - pos[j, 0]
            dy = py - pos[j, 1]
            lj = smoothing[j]
            f, _ = kernel_q2(kind, (dx * dx + dy * dy) / (lj * lj), dim, support, shift)
            w = mass[j] / depth[j] * norm * f / ipow(lj, dim)
            den += w
            for c in range(values.shape[1]):
                out[p, c] += w * values[j, c]
        if den > 0:
            for c in range(values.shape[1]):
                out[p, c] /= den


@njit(cache=True)
def kernel_matrix(pos, smoothing, source, is_real, offsets, nbr, n_real, dim, kind, support, shift, norm):
    """CSR (indptr, indices, data) of the summation operator h_i = sum_j M_ij m_source(j), ghosts folded
    onto their sources: rows and columns are real-particle indices (`source` maps sorted positions to
    them). Only the pairs inside the support are kept (the list holds more); a ghost and its source in
    one row stay two entries, which scipy sums. Built in place, without COO triplets (24 bytes an entry
    more, the fit's peak memory at 1e5 particles)."""
    indptr = np.zeros(n_real + 1, dtype=np.int64)
    for i in range(pos.shape[0]):
        if is_real[i]:
            inv_l2 = 1.0 / (smoothing[i] * smoothing[i])
            for k in range(offsets[i], offsets[i + 1]):
                j = nbr[k]
                dx = pos[i, 0] - pos[j, 0]
                dy = pos[i, 1] - pos[j, 1]
                if (dx * dx + dy * dy) * inv_l2 < support * support:
                    indptr[source[i] + 1] += 1
    for r in range(n_real):
        indptr[r + 1] += indptr[r]
    indices = np.empty(indptr[n_real], dtype=np.int32)
    data = np.empty(indptr[n_real])
    for i in range(pos.shape[0]):
        if not is_real[i]:
            continue
        l = smoothing[i]
        inv_l2 = 1.0 / (l * l)
        inv_ld = norm / ipow(l, dim)
        fill = indptr[source[i]]
        for k in range(offsets[i], offsets[i + 1]):
            j = nbr[k]
            dx = pos[i, 0] - pos[j, 0]
            dy = pos[i, 1] - pos[j, 1]
            q2 = (dx * dx + dy * dy) * inv_l2
            if q2 < support * support:
                f, _ = kernel_q2(kind, q2, dim, support, shift)
                indices[fill] = source[j]
                data[fill] = f * inv_ld
                fill += 1
    return indptr, indices, data


@njit(cache=True, parallel=True)
def dry_cell_sums(points, smoothing, level, cell_pos, cell_area, cell_bed, offsets, nbr, dim, kind, support,
                  shift, norm, weight_sum, drop):
    """Over the dry seeding cells d within particle i's support: weight_sum_i = sum_d A_d W(x_i - x_d, l_i)
    and drop_i = max_d (level_i - z_d), how far the particle's free surface stands above the dry
    beds it reaches (> 0: a cliff of water over dry land; <= 0: a shoreline); -inf when none."""
    for i in prange(points.shape[0]):
        l = smoothing[i]
        inv_ld = norm / ipow(l, dim)
        total = 0.0
        highest = -np.inf
        for k in range(offsets[i], offsets[i + 1]):
            d = nbr[k]
            dx = points[i, 0] - cell_pos[d, 0]
            dy = points[i, 1] - cell_pos[d, 1]
            f, _ = kernel_q2(kind, (dx * dx + dy * dy) / (l * l), dim, support, shift)
            if f > 0.0:
                total += cell_area[d] * f * inv_ld
                highest = max(highest, level[i] - cell_bed[d])
        weight_sum[i] = total
        drop[i] = highest

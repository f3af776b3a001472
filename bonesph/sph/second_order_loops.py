"""The per-particle bodies of the second-order kernel correction (quadratic fields exact),
written once for the CPU and the GPU like :mod:`bonesph.sph.particle_loops`, whose
first-order bodies and conventions they follow (registered device functions; scratch
arrays passed in).

Equations: a weighted least-squares fit of the gradient and the Hessian over the
neighbours (gradient2_body), and the momentum equation its transpose (forces2_body);
see ``SolverSettings.correction_order``.
"""

from __future__ import annotations

from bonesph.sph.pair_physics import correction_inverse, moment_rows9
from bonesph.sph.particle_loops import pair_gradient, pair_stabilisation
from bonesph.sph.retarget import device_function

__all__ = ["quadratic_basis", "pair_basis", "gradient2_body", "pair_vectors2_body", "stress_term2_body",
           "forces2_body"]


@device_function
def quadratic_basis(d0, d1, d2, inv_h, P):
    """P = (d, (d0^2, d1^2, d2^2, d1 d2, d0 d2, d0 d1) / h): the basis of the second-order
    correction at offset d = x_j - x_i (the quadratic terms scaled by 1/h so that all nine
    are of the size of d)."""
    P[0] = d0
    P[1] = d1
    P[2] = d2
    P[3] = d0 * d0 * inv_h
    P[4] = d1 * d1 * inv_h
    P[5] = d2 * d2 * inv_h
    P[6] = d1 * d2 * inv_h
    P[7] = d0 * d2 * inv_h
    P[8] = d0 * d1 * inv_h


@device_function
def pair_basis(i, j, p, x, fw, inv_h, P):
    """The second-order terms of pair (i, j): P = P(d) for d = x_j - x_i (quadratic_basis),
    and the returned weight psi_ij = grad_i W_ij . d / |d|^2 (0 for coincident particles)."""
    d0 = x[j, 0] - x[i, 0]
    d1 = x[j, 1] - x[i, 1]
    d2 = x[j, 2] - x[i, 2]
    quadratic_basis(d0, d1, d2, inv_h, P)
    r2 = d0 * d0 + d1 * d1 + d2 * d2
    if r2 <= 0.0:
        return 0.0 * x[i, 0]
    g0, g1, g2 = pair_gradient(i, j, p, x, fw)
    return (g0 * d0 + g1 * d1 + g2 * d2) / r2


@device_function
def gradient2_body(i, x, v, m, rho, rows, jlist, fw, h, det_min, s_min, piv_min, A3, active, L,
                   Am, T, P, Lf, sc, z, out9, Mt, out, S, Q):
    """Second-order corrected gradient of particle i (exact for quadratic fields).

    With d = x_j - x_i, psi_ij = grad_i W_ij . d / |d|^2 >= 0 (grad_i W_ij = psi d) and
    the basis P(d) (quadratic_basis), the weighted least-squares fit of
    u_j - u_i = grad u . d + 1/2 d . H . d over the neighbours gives
    grad u_i = 1/rho_i sum_j m_j (u_j - u_i) (x) g_ij,  g_ij = psi_ij A3_i P(d),
    A3_i = rows 0-2 of A_i^-1, A_i = 1/rho_i sum_j m_j psi_ij P P^T (9 x 9). With the basis
    cut to d, A3 = [C_i, 0] and g_ij = C_i grad_i W_ij: the first-order correction. A
    neighbourhood that cannot fit a quadratic (pivot below piv_min, moment_rows9) falls
    back to exactly that, regularised as in correction_body. active[i] = 2 (second
    order), 1 (first order, full inverse) or 0 (first order, regularised).
    """
    for a in range(9):
        for b in range(9):
            Am[a, b] = 0.0 * x[i, 0]
    for a in range(3):
        for b in range(9):
            T[a, b] = 0.0 * x[i, 0]
    inv_h = 1.0 / h
    for p in range(rows[i, 0], rows[i, 1]):
        j = jlist[p]
        f = m[j] / rho[i] * pair_basis(i, j, p, x, fw, inv_h, P)
        for a in range(9):
            fa = f * P[a]
            for b in range(a, 9):
                Am[a, b] += fa * P[b]
        e0 = f * (v[j, 0] - v[i, 0])
        e1 = f * (v[j, 1] - v[i, 1])
        e2 = f * (v[j, 2] - v[i, 2])
        for b in range(9):
            T[0, b] += e0 * P[b]
            T[1, b] += e1 * P[b]
            T[2, b] += e2 * P[b]
    for a in range(9):
        for b in range(a + 1, 9):
            Am[b, a] = Am[a, b]
    ok = moment_rows9(Am, Lf, sc, z, piv_min, out9)
    if ok != 0.0:
        active[i] = 2.0
        for a in range(3):
            for b in range(9):
                A3[i, a, b] = out9[a, b]
    else:
        # first order: M^T = A_i[:3, :3] (grad_i W = psi d), as correction_body builds it
        for a in range(3):
            for b in range(3):
                Mt[a, b] = Am[a, b]
        active[i] = correction_inverse(Mt, det_min, s_min, out, S, Q)
        for a in range(3):
            for b in range(3):
                A3[i, a, b] = out[a, b]
            for b in range(3, 9):
                A3[i, a, b] = 0.0 * x[i, 0]
    for a in range(3):
        for b in range(3):
            s = 0.0 * x[i, 0]
            for k in range(9):
                s += T[a, k] * A3[i, b, k]
            L[i, a, b] = s


@device_function
def pair_vectors2_body(i, x, rows, jlist, fw, h, A3, g, P):
    """g_ij = psi_ij A3_i P(d) for every neighbour j of particle i: the pair vectors of the
    second-order gradient, grad u_i = 1/rho_i sum_j m_j (u_j - u_i) (x) g_ij (gradient2_body
    forms the same sum without storing them; the static operator of bonesph stiffness
    needs them one by one)."""
    inv_h = 1.0 / h
    for p in range(rows[i, 0], rows[i, 1]):
        psi = pair_basis(i, jlist[p], p, x, fw, inv_h, P)
        for a in range(3):
            t = 0.0 * x[i, 0]
            for k in range(9):
                t += A3[i, a, k] * P[k]
            g[p, a] = psi * t


@device_function
def stress_term2_body(i, sig, A3, rho, S2):
    """S2_i = sigma_i A3_i / rho_i^2 (3 x 9): the particle's own factor in forces2_body."""
    ri2 = 1.0 / (rho[i] * rho[i])
    for a in range(3):
        for k in range(9):
            S2[i, a, k] = (sig[i, a, 0] * A3[i, 0, k] + sig[i, a, 1] * A3[i, 1, k] + sig[i, a, 2] * A3[i, 2, k]) * ri2


@device_function
def forces2_body(i, x, v, m, rho, c_sound, h, hs, S2, R, rows, jlist, w, fw, av_alpha, av_beta, as_n, w_dp, acc,
                 power_av, power_as, P, L, av_recon):
    """Acceleration of particle i with the second-order correction [mm/s^2]:
    a_i = sum_j m_j [sig_i g_ij / rho_i^2 - sig_j g_ji / rho_j^2 + stabilisation], the
    transpose of gradient2_body's gradient (so the internal power is -sum V sig : L, as
    in first order), with g_ij = psi A3_i P(d), g_ji = psi A3_j P(-d): the linear part of
    P is odd in d, the quadratic part even. With A3 = [C, 0] this is forces_body. h scales
    the basis (one constant for every row, as in gradient2_body); hs, the particles'
    smoothing lengths, is what the stabilisation reads (pair_stabilisation)."""
    a0 = 0.0 * x[i, 0]
    a1 = 0.0 * x[i, 0]
    a2 = 0.0 * x[i, 0]
    pav = 0.0 * x[i, 0]
    pas = 0.0 * x[i, 0]
    inv_h = 1.0 / h
    for p in range(rows[i, 0], rows[i, 1]):
        j = jlist[p]
        psi = pair_basis(i, j, p, x, fw, inv_h, P)
        t0 = 0.0 * x[i, 0]
        t1 = 0.0 * x[i, 0]
        t2 = 0.0 * x[i, 0]
        for k in range(3):
            t0 += (S2[i, 0, k] + S2[j, 0, k]) * P[k]
            t1 += (S2[i, 1, k] + S2[j, 1, k]) * P[k]
            t2 += (S2[i, 2, k] + S2[j, 2, k]) * P[k]
        for k in range(3, 9):
            t0 += (S2[i, 0, k] - S2[j, 0, k]) * P[k]
            t1 += (S2[i, 1, k] - S2[j, 1, k]) * P[k]
            t2 += (S2[i, 2, k] - S2[j, 2, k]) * P[k]
        t0 *= psi
        t1 *= psi
        t2 *= psi
        if av_alpha > 0.0 or av_beta > 0.0 or as_n > 0:
            g0, g1, g2 = pair_gradient(i, j, p, x, fw)
            s0, s1, s2, dav, das = pair_stabilisation(i, j, p, g0, g1, g2, x, v, m, rho, c_sound, hs, R, w,
                                                      av_alpha, av_beta, as_n, w_dp, L, av_recon)
            t0 += s0
            t1 += s1
            t2 += s2
            pav += dav
            pas += das
        a0 += m[j] * t0
        a1 += m[j] * t1
        a2 += m[j] * t2
    acc[i, 0] = a0
    acc[i, 1] = a1
    acc[i, 2] = a2
    power_av[i] = pav
    power_as[i] = pas

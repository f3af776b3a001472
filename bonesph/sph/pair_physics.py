"""Small single-source physics functions used inside the pair and particle loops.

Each compiles with ``numba.njit`` (CPU) and ``numba.cuda.jit(device=True)`` (GPU) through
:func:`bonesph.sph.backend.compile_family`: no allocation, scratch arrays passed in.
"""

from __future__ import annotations

import math

__all__ = ["monaghan_viscosity", "inv3_or_identity", "sym_eig3", "pinv3", "correction_inverse",
           "artificial_stress_tensor", "moment_rows9"]


def monaghan_viscosity(dx, dy, dz, vx, vy, vz, h, c_mean, rho_mean, alpha, beta):
    """Monaghan (1992) artificial viscosity Pi_ij [mm^5/(t s^2) = MPa/(t/mm^3)^... i.e. stress/rho^2 x rho]:

        mu_ij = h v_ij . x_ij / (r_ij^2 + 0.01 h^2)     if v_ij . x_ij < 0, else Pi = 0
        Pi_ij = (-alpha c_ij mu_ij + beta mu_ij^2) / rho_ij

    with c_ij, rho_ij the pair means. Enters the momentum equation like p/rho^2.
    """
    # a select instead of a branch: receding pairs give mu = 0, so Pi = 0 exactly, and the
    # pair loop has no unpredictable branch (half the pairs approach); NaN stays NaN
    vr = vx * dx + vy * dy + vz * dz
    vr = 0.0 * vr if vr >= 0.0 else vr
    r2 = dx * dx + dy * dy + dz * dz
    mu = h * vr / (r2 + 0.01 * h * h)
    return (-alpha * c_mean * mu + beta * mu * mu) / rho_mean


def inv3_or_identity(A, det_min, out):
    """out = A^-1 when |det A| > det_min, else the identity.

    The kernel-gradient correction matrix is singular for particles whose neighbours lie
    in a plane or on a line (struts one particle thick); there the correction is switched
    off rather than amplifying round-off. Returns 1.0 if inverted, 0.0 if not.
    """
    c00 = A[1, 1] * A[2, 2] - A[1, 2] * A[2, 1]
    c01 = A[1, 2] * A[2, 0] - A[1, 0] * A[2, 2]
    c02 = A[1, 0] * A[2, 1] - A[1, 1] * A[2, 0]
    det = A[0, 0] * c00 + A[0, 1] * c01 + A[0, 2] * c02
    if abs(det) <= det_min:
        for a in range(3):
            for b in range(3):
                out[a, b] = 1.0 if a == b else 0.0
        return 0.0
    inv = 1.0 / det
    out[0, 0] = c00 * inv
    out[1, 0] = c01 * inv
    out[2, 0] = c02 * inv
    out[0, 1] = (A[0, 2] * A[2, 1] - A[0, 1] * A[2, 2]) * inv
    out[1, 1] = (A[0, 0] * A[2, 2] - A[0, 2] * A[2, 0]) * inv
    out[2, 1] = (A[0, 1] * A[2, 0] - A[0, 0] * A[2, 1]) * inv
    out[0, 2] = (A[0, 1] * A[1, 2] - A[0, 2] * A[1, 1]) * inv
    out[1, 2] = (A[0, 2] * A[1, 0] - A[0, 0] * A[1, 2]) * inv
    out[2, 2] = (A[0, 0] * A[1, 1] - A[0, 1] * A[1, 0]) * inv
    return 1.0


def sym_eig3(A, Q):
    """Eigen-decomposition of a symmetric 3x3 matrix by cyclic Jacobi rotations.

    On return A is diagonal (the eigenvalues) and Q holds the eigenvectors as columns, so
    that A_in = Q diag(A_out) Q^T. Converges quadratically; 8 sweeps reach round-off.
    """
    for a in range(3):
        for b in range(3):
            Q[a, b] = 1.0 if a == b else 0.0
    for sweep in range(8):
        off = A[0, 1] * A[0, 1] + A[0, 2] * A[0, 2] + A[1, 2] * A[1, 2]
        diag = A[0, 0] * A[0, 0] + A[1, 1] * A[1, 1] + A[2, 2] * A[2, 2]
        if off <= 1e-30 * diag or off == 0.0:
            break
        for p in range(2):
            for q in range(p + 1, 3):
                apq = A[p, q]
                if apq == 0.0:
                    continue
                theta = (A[q, q] - A[p, p]) / (2.0 * apq)
                t = 1.0 / (abs(theta) + math.sqrt(theta * theta + 1.0))
                if theta < 0.0:
                    t = -t
                c = 1.0 / math.sqrt(t * t + 1.0)
                s = t * c
                for k in range(3):
                    akp = A[k, p]
                    akq = A[k, q]
                    A[k, p] = c * akp - s * akq
                    A[k, q] = s * akp + c * akq
                for k in range(3):
                    apk = A[p, k]
                    aqk = A[q, k]
                    A[p, k] = c * apk - s * aqk
                    A[q, k] = s * apk + c * aqk
                for k in range(3):
                    qkp = Q[k, p]
                    qkq = Q[k, q]
                    Q[k, p] = c * qkp - s * qkq
                    Q[k, q] = s * qkp + c * qkq


def artificial_stress_tensor(sig, rho, eps, out, Q):
    """Gray, Monaghan & Swift (2001) artificial stress R [stress / density^2].

    In the principal frame of sigma: R'_aa = -eps sigma'_aa / rho^2 where sigma'_aa > 0
    (tension), 0 otherwise; R = Q R' Q^T. It enters the momentum equation as
    sum_j m_j f_ij^n (R_i + R_j) . grad W, f_ij = W(r_ij)/W(dp), and damps the tensile
    instability. ``sig`` is overwritten (it becomes diagonal).
    """
    sym_eig3(sig, Q)
    r2 = 1.0 / (rho * rho)
    for a in range(3):
        for b in range(3):
            out[a, b] = 0.0 * r2
    for k in range(3):
        lam = sig[k, k]
        if lam > 0.0:
            rk = -eps * lam * r2
            for a in range(3):
                for b in range(3):
                    out[a, b] += rk * Q[a, k] * Q[b, k]


def pinv3(A, rel_tol, out, S, Q, s_min=0.0):
    """Moore-Penrose pseudo-inverse of a 3x3 matrix: A+ = (A^T A)+ A^T.

    (A^T A) is symmetric, so its pseudo-inverse comes from the Jacobi eigen-decomposition,
    dropping eigenvalues below rel_tol x the largest. ``S`` and ``Q`` are scratch.
    With ``s_min`` > 0 the inverse is regularised: each eigenvalue l = sigma^2 of A^T A
    is replaced by max(l, s_min^2), so a singular value sigma of A maps to
    sigma / max(sigma, s_min)^2 <= 1 / s_min (exact 1/sigma for sigma >= s_min, and
    going smoothly to 0 as sigma -> 0, like the pseudo-inverse).
    Returns the rank kept (0..3).
    """
    for a in range(3):
        for b in range(3):
            acc = 0.0 * A[0, 0]
            for k in range(3):
                acc += A[k, a] * A[k, b]
            S[a, b] = acc
    sym_eig3(S, Q)
    lmax = max(S[0, 0], max(S[1, 1], S[2, 2]))
    rank = 0.0
    # (A^T A)+ = Q diag(1/l) Q^T on the kept eigenvalues; then times A^T
    for a in range(3):
        for b in range(3):
            out[a, b] = 0.0 * A[0, 0]
    for k in range(3):
        lam = S[k, k]
        if lam > rel_tol * lmax and lam > 0.0:
            rank += 1.0
            inv = 1.0 / max(lam, s_min * s_min)
            for a in range(3):
                for b in range(3):
                    # out += inv q_k q_k^T A^T  ->  out[a, b] += inv q_ka sum_c q_kc A[b, c]
                    qa = Q[a, k] * inv
                    qa_at = 0.0 * A[0, 0]
                    for c in range(3):
                        qa_at += Q[c, k] * A[b, c]
                    out[a, b] += qa * qa_at
    return rank


def correction_inverse(A, det_min, s_min, out, S, Q):
    """C = A^-1 when |det A| > det_min and ||A^-1||_inf <= 1 / s_min, else the
    regularised pseudo-inverse (pinv3 with s_min): rank-deficient neighbourhoods (a strut
    one particle thick) keep their spanned directions corrected, and nearly singular ones
    get a correction bounded by 1 / s_min instead of one that amplifies the gradient (and
    the particle's effective stiffness) without bound. ||A^-1||_2 <= ||A^-1||_inf, so the
    full inverse is only kept where every singular value is >= s_min, where the
    regularised inverse equals it. Returns 1.0 when the full inverse was used, else 0.0."""
    full = inv3_or_identity(A, det_min, out)
    if full != 0.0 and s_min > 0.0:
        norm = 0.0 * A[0, 0]
        for a in range(3):
            row = abs(out[a, 0]) + abs(out[a, 1]) + abs(out[a, 2])
            if row > norm:
                norm = row
        if norm * s_min > 1.0:
            full = 0.0
    if full == 0.0:
        # regularised: nothing to drop but exact zeros; plain pseudo-inverse: drop the
        # directions below 1e-3 of the largest eigenvalue
        pinv3(A, 1e-14 if s_min > 0.0 else 1e-3, out, S, Q, s_min)
    return full


def moment_rows9(A, Lf, sc, z, piv_min, out):
    """First three rows of A^-1 for the symmetric 9x9 moment matrix of the second-order
    correction (particle_loops.gradient2_body), by a Cholesky factor of the Jacobi-scaled
    matrix A_hat = S A S (S = diag(A)^-1/2, unit diagonal). A pivot of that factor is the
    part of one basis function not spanned by the ones before it (1 = independent, 0 =
    dependent): below piv_min the neighbourhood cannot fit a quadratic (a strut one or two
    particles thick, a corner) and 0.0 is returned with out untouched; else out = rows 0-2
    of A^-1 = S A_hat^-1 S and 1.0."""
    for k in range(9):
        if not A[k, k] > 0.0:
            return 0.0
        sc[k] = 1.0 / math.sqrt(A[k, k])
    for j in range(9):
        s = A[j, j] * sc[j] * sc[j]
        for k in range(j):
            s -= Lf[j, k] * Lf[j, k]
        if s < piv_min:
            return 0.0
        Lf[j, j] = math.sqrt(s)
        for i in range(j + 1, 9):
            t = A[i, j] * sc[i] * sc[j]
            for k in range(j):
                t -= Lf[i, k] * Lf[j, k]
            Lf[i, j] = t / Lf[j, j]
    for c in range(3):
        # A_hat z = e_c: forward (L y = e_c, y kept in z), then back (L^T z = y)
        for i in range(9):
            t = (1.0 if i == c else 0.0) + 0.0 * A[0, 0]
            for k in range(i):
                t -= Lf[i, k] * z[k]
            z[i] = t / Lf[i, i]
        for i in range(8, -1, -1):
            t = z[i]
            for k in range(i + 1, 9):
                t -= Lf[k, i] * z[k]
            z[i] = t / Lf[i, i]
        for b in range(9):
            out[c, b] = sc[c] * z[b] * sc[b]
    return 1.0

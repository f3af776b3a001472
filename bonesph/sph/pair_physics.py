"""Small single-source physics functions used inside the pair and particle loops.

Each compiles with ``numba.njit`` (CPU) and ``numba.cuda.jit(device=True)`` (GPU) through
:func:`bonesph.sph.retarget.compiled` (each is a registered :func:`~bonesph.sph.retarget.device_function`): no allocation, scratch arrays passed in.
"""

from __future__ import annotations

import math

from bonesph.sph.retarget import device_function

__all__ = ["viscosity_of_approach", "reconstructed_approach", "inv3_or_identity", "sym_eig3", "pinv3",
           "regularised_inverse", "correction_inverse",
           "artificial_stress_tensor", "moment_rows9"]


@device_function
def viscosity_of_approach(vr, r2, h, c_mean, rho_mean, alpha, beta):
    """Monaghan (1992) artificial viscosity Pi_ij [mm^5/(t s^2) = MPa/(t/mm^3)^... i.e. stress/rho^2 x rho]
    from the pair's approach vr = v_ij . x_ij and r^2 = |x_ij|^2:

        mu_ij = h vr / (r_ij^2 + 0.01 h^2)     if vr < 0, else Pi = 0
        Pi_ij = (-alpha c_ij mu_ij + beta mu_ij^2) / rho_ij

    with c_ij, rho_ij the pair means. Enters the momentum equation like p/rho^2. The pair
    loop passes v_ij . x_ij, or its reconstruction (:func:`reconstructed_approach`).
    """
    # a select instead of a branch: receding pairs give mu = 0, so Pi = 0 exactly, and the
    # pair loop has no unpredictable branch (half the pairs approach); NaN stays NaN
    # one division: Pi = mu (beta mu - alpha c) / rho = hv (beta hv - alpha c den) /
    # (rho den^2) with hv = h v.x, den = r^2 + 0.01 h^2 (the pair loop's only divisions)
    vr = 0.0 * vr if vr >= 0.0 else vr
    den = r2 + 0.01 * h * h
    hv = h * vr
    return hv * (beta * hv - alpha * c_mean * den) / (rho_mean * den * den)


@device_function
def reconstructed_approach(i, j, dx, dy, dz, vr, L):
    """The approach v_ij . x_ij less the part the velocity field's linear part explains:
    what the viscosity damps when solver.av_reconstruct is on.

    Monaghan's viscosity acts on the whole velocity difference, so a smooth compression
    (a crush front, the bone under an implant) pays a bulk viscous stress of about
    alpha rho c h |grad v|, proportional to the loading rate and to h: the rate and
    resolution dependence of a quasi-static run. With the velocity gradients L_i, L_j of
    both particles (the step's own), the linear field predicts a_i = x_ij . L_i x_ij and
    a_j; their limited mean, phi (a_i + a_j) / 2 with phi = 2 a_i a_j / (a_i^2 + a_j^2)
    (1 where the two agree, falling to 0 where they differ or change sign: a jump or
    particle noise, which keep the full viscosity), is taken off vr (the idea of
    Christensen 1990's and Frontiere, Raskin & Owen 2017's (J Comput Phys 332:160)
    reconstructed viscosities, written here for the pair approach). The result is the
    less approaching of vr and the reconstruction, so the viscosity never exceeds
    Monaghan's and its dissipation stays >= 0."""
    ai = (dx * (L[i, 0, 0] * dx + L[i, 0, 1] * dy + L[i, 0, 2] * dz)
          + dy * (L[i, 1, 0] * dx + L[i, 1, 1] * dy + L[i, 1, 2] * dz)
          + dz * (L[i, 2, 0] * dx + L[i, 2, 1] * dy + L[i, 2, 2] * dz))
    aj = (dx * (L[j, 0, 0] * dx + L[j, 0, 1] * dy + L[j, 0, 2] * dz)
          + dy * (L[j, 1, 0] * dx + L[j, 1, 1] * dy + L[j, 1, 2] * dz)
          + dz * (L[j, 2, 0] * dx + L[j, 2, 1] * dy + L[j, 2, 2] * dz))
    prod = ai * aj
    phi = 0.0 * prod
    if prod > 0.0:  # then ai^2 + aj^2 > 0
        phi = 2.0 * prod / (ai * ai + aj * aj)
    vr2 = vr - 0.5 * phi * (ai + aj)
    return vr2 if vr2 > vr else vr


@device_function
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


@device_function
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


@device_function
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


@device_function
def pinv3(A, rel_tol, out, S, Q, s_min=0.0):
    """Moore-Penrose pseudo-inverse of a 3x3 matrix: A+ = (A^T A)+ A^T.

    (A^T A) is symmetric, so its pseudo-inverse comes from the Jacobi eigen-decomposition,
    dropping eigenvalues below rel_tol x the largest. ``S`` and ``Q`` are scratch.
    With ``s_min`` > 0 the inverse is regularised: each eigenvalue l = sigma^2 of A^T A
    is replaced by max(l, s_min^2), so a singular value sigma of A maps to
    sigma / max(sigma, s_min)^2 <= 1 / s_min (exact 1/sigma for sigma >= s_min, and
    going smoothly to 0 as sigma -> 0, like the pseudo-inverse); the solver computes that
    one in closed form (regularised_inverse) and keeps this as its reference (tests).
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


@device_function
def _clamped_recip(l, s2):
    """g(l) = 1 / max(l, s2): the regularised reciprocal of an eigenvalue of A^T A."""
    return 1.0 / max(l, s2)


@device_function
def _clamped_recip_dd(a, b, s2):
    """First divided difference g[a, b] = (g(a) - g(b)) / (a - b) of g(l) = 1/max(l, s2),
    a <= b, in forms without cancellation: -1/(a b) where both are >= s2, 0 where both are
    <= s2, and -(b - s2) / (s2 b (b - a)) across the kink (there b - a >= b - s2 > 0)."""
    if a >= s2:
        return -1.0 / (a * b)
    if b <= s2:
        return 0.0 * a
    return -(b - s2) / (s2 * b * (b - a))


@device_function
def regularised_inverse(A, s2, out, S):
    """out = g(A^T A) A^T with g(l) = 1 / max(l, s2): the regularised pseudo-inverse of a
    3x3 matrix (pinv3 with s_min = sqrt(s2)) without an eigenvector iteration.

    S = A^T A. Its eigenvalue farthest from the other two, lam, comes from the
    trigonometric solution of the characteristic cubic (Smith 1961; accurate for that
    one root, whose derivative with respect to the angle vanishes where the other two
    meet), its unit eigenvector u from the largest cross product of two rows of
    S - lam I. The other two are m -+ d with m = (tr S - lam) / 2 and
    d^2 = ||Y||_F^2 / 2, Y = S - m I - (lam - m) u u^T (S restricted to the plane
    normal to u, minus its mean): sums of squares of small entries, so close eigenvalues
    keep their absolute accuracy (from the cubic's invariants alone they lose half the
    digits). Then, with mu1 = m - d, mu2 = m + d,

        g(S) = g(mu1) I + (g(lam) - g(mu1)) u u^T + g[mu1, mu2] (Y + d (I - u u^T)),

    which maps u to g(lam) u and the plane's eigenvectors to g(mu1), g(mu2); g[a, b] is
    the divided difference (_clamped_recip_dd). ``S`` is scratch. Equal to pinv3 to
    round-off (tests/unit/test_sph_core.py) in about a third of its time (158 against
    500 ns).
    """
    for a in range(3):
        for b in range(a, 3):
            acc = 0.0 * A[0, 0]
            for k in range(3):
                acc += A[k, a] * A[k, b]
            S[a, b] = acc
            S[b, a] = acc
    q = (S[0, 0] + S[1, 1] + S[2, 2]) / 3.0
    b0 = S[0, 0] - q
    b1 = S[1, 1] - q
    b2 = S[2, 2] - q
    p2 = b0 * b0 + b1 * b1 + b2 * b2 + 2.0 * (S[0, 1] * S[0, 1] + S[0, 2] * S[0, 2] + S[1, 2] * S[1, 2])
    if p2 <= 1e-30 * q * q:
        # S = q I to round-off
        gq = _clamped_recip(q, s2)
        for a in range(3):
            for b in range(3):
                out[a, b] = gq * A[b, a]
        return
    pp = math.sqrt(p2 / 6.0)
    det = (b0 * (b1 * b2 - S[1, 2] * S[1, 2]) - S[0, 1] * (S[0, 1] * b2 - S[1, 2] * S[0, 2])
           + S[0, 2] * (S[0, 1] * S[1, 2] - b1 * S[0, 2]))
    r = min(max(0.5 * det / (pp * pp * pp), -1.0), 1.0)
    phi = math.acos(r) / 3.0
    if r >= 0.0:
        lam = q + 2.0 * pp * math.cos(phi)  # the largest: the two smaller ones are the pair
    else:
        lam = q + 2.0 * pp * math.cos(phi + 2.0943951023931957)  # the smallest (+ 2 pi / 3)
    # u: the largest of the three cross products of rows of S - lam I
    best = -1.0
    u0 = u1 = u2 = 0.0 * q
    for k in range(3):
        ia = 0 if k < 2 else 1
        ib = 1 if k == 0 else 2
        x0 = S[ia, 0] - lam if ia == 0 else S[ia, 0]
        x1 = S[ia, 1] - lam if ia == 1 else S[ia, 1]
        x2 = S[ia, 2]
        y0 = S[ib, 0]
        y1 = S[ib, 1] - lam if ib == 1 else S[ib, 1]
        y2 = S[ib, 2] - lam if ib == 2 else S[ib, 2]
        c0 = x1 * y2 - x2 * y1
        c1 = x2 * y0 - x0 * y2
        c2 = x0 * y1 - x1 * y0
        nc = c0 * c0 + c1 * c1 + c2 * c2
        if nc > best:
            best = nc
            u0 = c0
            u1 = c1
            u2 = c2
    inv_n = 1.0 / math.sqrt(best)
    u0 *= inv_n
    u1 *= inv_n
    u2 *= inv_n
    m = 0.5 * (3.0 * q - lam)
    # Y = S - m I - (lam - m) u u^T into out (symmetric, both triangles), and ||Y||_F^2
    e = lam - m
    ysq = 0.0 * q
    for a in range(3):
        ua = u0 if a == 0 else (u1 if a == 1 else u2)
        for b in range(a, 3):
            ub = u0 if b == 0 else (u1 if b == 1 else u2)
            y = S[a, b] - e * ua * ub
            if a == b:
                y -= m
                ysq += y * y
            else:
                ysq += 2.0 * y * y
            out[a, b] = y
            out[b, a] = y
    d = math.sqrt(0.5 * ysq)
    mu1 = m - d
    g_mu1 = _clamped_recip(mu1, s2)
    g_u = _clamped_recip(lam, s2) - g_mu1
    g12 = _clamped_recip_dd(mu1, m + d, s2)
    # G into S (S is not needed any more)
    for a in range(3):
        ua = u0 if a == 0 else (u1 if a == 1 else u2)
        for b in range(a, 3):
            ub = u0 if b == 0 else (u1 if b == 1 else u2)
            gab = (g_u - g12 * d) * ua * ub + g12 * out[a, b]
            if a == b:
                gab += g_mu1 + g12 * d
            S[a, b] = gab
            S[b, a] = gab
    for a in range(3):
        for b in range(3):
            out[a, b] = S[a, 0] * A[b, 0] + S[a, 1] * A[b, 1] + S[a, 2] * A[b, 2]


@device_function
def correction_inverse(A, det_min, s_min, out, S, Q):
    """C = A^-1 when |det A| > det_min and ||A^-1||_inf <= 1 / s_min, else the
    regularised pseudo-inverse V diag(sigma / max(sigma, s_min)^2) U^T of A = U diag(sigma)
    V^T (regularised_inverse; pinv3 without s_min): rank-deficient neighbourhoods (a strut
    one particle thick) keep their spanned directions corrected, and nearly singular ones
    get a correction bounded by 1 / s_min instead of one that amplifies the gradient (and
    the particle's effective stiffness) without bound.

    The row-sum norm is a cheap proxy for the smallest singular value: ||A^-1||_2 lies
    within [1/sqrt(3), sqrt(3)] ||A^-1||_inf, so the full inverse is kept for every sigma_min
    >= sqrt(3) s_min and replaced for every sigma_min < s_min / sqrt(3); between the two it
    depends on the orientation. (Where it is kept, ||C||_2 <= sqrt(3) / s_min.) Returns 1.0
    when the full inverse was used, else 0.0."""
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
        if s_min > 0.0:
            regularised_inverse(A, s_min * s_min, out, S)
        else:
            # plain pseudo-inverse: drop the directions below 1e-3 of the largest eigenvalue
            pinv3(A, 1e-3, out, S, Q)
    return full


@device_function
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

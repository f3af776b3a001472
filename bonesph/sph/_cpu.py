"""CPU launch loops (Numba, parallel over particles with prange).

Imported lazily by the solver. The physics inside the loops comes from the single-source
functions in kernels.py and pair_physics.py, compiled for the CPU by
:func:`bonesph.sph.backend.compile_family`.
"""

from __future__ import annotations

import numba as nb
import numpy as np

from bonesph.sph import kernels as _k
from bonesph.sph import pair_physics as _pp
from bonesph.sph.backend import SERIAL_BELOW, compile_family



class _TwoWay:
    """A loop compiled twice, parallel (prange over cores) and serial; picks by size."""

    def __init__(self, fn):
        import types as _types

        self.parallel = nb.njit(parallel=True, cache=True)(fn)
        clone = _types.FunctionType(fn.__code__, fn.__globals__, fn.__name__ + "_serial", fn.__defaults__,
                                    fn.__closure__)
        clone.__qualname__ = fn.__qualname__ + "_serial"
        self.serial = nb.njit(parallel=False, cache=True)(clone)
        self.__doc__ = fn.__doc__
        self.__name__ = fn.__name__

    def __call__(self, first, *args):
        f = self.serial if first.shape[0] < SERIAL_BELOW else self.parallel
        return f(first, *args)


_K = compile_family([_k.cubic_w, _k.cubic_dwdr, _k.wendland_w, _k.wendland_dwdr, _k.kernel_w, _k.kernel_dwdr])
kernel_w = _K.kernel_w
kernel_dwdr = _K.kernel_dwdr
_P = compile_family([_pp.inv3_or_identity, _pp.monaghan_viscosity, _pp.sym_eig3, _pp.artificial_stress_tensor,
                     _pp.pinv3, _pp.correction_inverse])
inv3_or_identity = _P.inv3_or_identity
correction_inverse = _P.correction_inverse
monaghan_viscosity = _P.monaghan_viscosity
artificial_stress_tensor = _P.artificial_stress_tensor


@nb.njit(cache=True)
def _cell_of(x, lo, cell_size, ncell, i):
    cx = min(int((x[i, 0] - lo[0]) / cell_size[0]), ncell[0] - 1)
    cy = min(int((x[i, 1] - lo[1]) / cell_size[1]), ncell[1] - 1)
    cz = min(int((x[i, 2] - lo[2]) / cell_size[2]), ncell[2] - 1)
    return cx, cy, cz


@nb.njit(cache=True)
def cell_sort(x, lo, cell_size, ncell):
    """Counting sort of particles by cell: (order, cell_start)."""
    n = x.shape[0]
    nc = ncell[0] * ncell[1] * ncell[2]
    cid = np.empty(n, dtype=np.int64)
    counts = np.zeros(nc + 1, dtype=np.int64)
    for i in range(n):
        cx, cy, cz = _cell_of(x, lo, cell_size, ncell, i)
        c = (cz * ncell[1] + cy) * ncell[0] + cx
        cid[i] = c
        counts[c + 1] += 1
    cell_start = np.cumsum(counts)
    fill = cell_start[:-1].copy()
    order = np.empty(n, dtype=np.int64)
    for i in range(n):
        c = cid[i]
        order[fill[c]] = i
        fill[c] += 1
    return order, cell_start


@_TwoWay
def count_neighbours(x, lo, cell_size, ncell, order, cell_start, radius, counts):
    """Number of particles within ``radius`` of each particle (self excluded)."""
    n = x.shape[0]
    r2max = radius * radius
    for i in nb.prange(n):
        cx, cy, cz = _cell_of(x, lo, cell_size, ncell, i)
        c = 0
        for dz in range(-1, 2):
            z = cz + dz
            if z < 0 or z >= ncell[2]:
                continue
            for dy in range(-1, 2):
                y = cy + dy
                if y < 0 or y >= ncell[1]:
                    continue
                # cells x-1 .. x+1 of this row are contiguous in the sorted order
                row = (z * ncell[1] + y) * ncell[0]
                xa = max(cx - 1, 0)
                xb = min(cx + 1, ncell[0] - 1)
                if True:
                    for p in range(cell_start[row + xa], cell_start[row + xb + 1]):
                        j = order[p]
                        if j == i:
                            continue
                        d0 = x[i, 0] - x[j, 0]
                        d1 = x[i, 1] - x[j, 1]
                        d2 = x[i, 2] - x[j, 2]
                        if d0 * d0 + d1 * d1 + d2 * d2 < r2max:
                            c += 1
        counts[i] = c


@_TwoWay
def fill_neighbours(x, lo, cell_size, ncell, order, cell_start, radius, h, kernel, start, jlist, w, gw):
    """Neighbour indices, W and grad_i W_ij, in cell order within each particle's row."""
    n = x.shape[0]
    r2max = radius * radius
    for i in nb.prange(n):
        cx, cy, cz = _cell_of(x, lo, cell_size, ncell, i)
        p_out = start[i]
        for dz in range(-1, 2):
            z = cz + dz
            if z < 0 or z >= ncell[2]:
                continue
            for dy in range(-1, 2):
                y = cy + dy
                if y < 0 or y >= ncell[1]:
                    continue
                # cells x-1 .. x+1 of this row are contiguous in the sorted order
                row = (z * ncell[1] + y) * ncell[0]
                xa = max(cx - 1, 0)
                xb = min(cx + 1, ncell[0] - 1)
                if True:
                    for p in range(cell_start[row + xa], cell_start[row + xb + 1]):
                        j = order[p]
                        if j == i:
                            continue
                        d0 = x[i, 0] - x[j, 0]
                        d1 = x[i, 1] - x[j, 1]
                        d2 = x[i, 2] - x[j, 2]
                        r2 = d0 * d0 + d1 * d1 + d2 * d2
                        if r2 < r2max:
                            r = np.sqrt(r2)
                            jlist[p_out] = j
                            w[p_out] = kernel_w(kernel, r, h)
                            f = kernel_dwdr(kernel, r, h) / r
                            gw[p_out, 0] = f * d0
                            gw[p_out, 1] = f * d1
                            gw[p_out, 2] = f * d2
                            p_out += 1


@_TwoWay
def correction_matrices(x, m, rho, start, jlist, gw, det_min, C, active):
    """Kernel-gradient correction C_i = M_i^-T (regularised), M_i = 1/rho_i sum_j m_j (x_j - x_i) (x) grad_i W_ij.

    Randles & Libersky 1996; Bonet & Lok 1999. Where |det M| <= det_min (neighbours in a
    plane or on a line: struts one particle thick) C is the pseudo-inverse, which corrects
    the directions the neighbourhood spans, and active[i] = 0.
    """
    n = x.shape[0]
    for i in nb.prange(n):
        M = np.zeros((3, 3))
        for p in range(start[i], start[i + 1]):
            j = jlist[p]
            vj = m[j] / rho[i]
            for a in range(3):
                dxa = x[j, a] - x[i, a]
                for b in range(3):
                    M[a, b] += vj * dxa * gw[p, b]
        Mt = np.empty((3, 3))
        for a in range(3):
            for b in range(3):
                Mt[a, b] = M[b, a]
        out = np.empty((3, 3))
        S = np.empty((3, 3))
        Q = np.empty((3, 3))
        active[i] = correction_inverse(Mt, det_min, out, S, Q)
        for a in range(3):
            for b in range(3):
                C[i, a, b] = out[a, b]


@_TwoWay
def velocity_gradient(x, v, m, rho, start, jlist, gw, C, use_correction, L):
    """L_i = 1/rho_i sum_j m_j (v_j - v_i) (x) C_i grad_i W_ij  [1/s]  (Libersky et al. 1993).

    The 1/rho_i weighting makes the internal power of :func:`forces` exactly
    -sum_i V_i sigma_i : L_i, so energy is conserved by the spatial discretisation.
    """
    n = x.shape[0]
    for i in nb.prange(n):
        l00 = l01 = l02 = l10 = l11 = l12 = l20 = l21 = l22 = 0.0 * v[i, 0]
        vi0 = v[i, 0]
        vi1 = v[i, 1]
        vi2 = v[i, 2]
        for p in range(start[i], start[i + 1]):
            j = jlist[p]
            f = m[j] / rho[i]
            g0 = gw[p, 0]
            g1 = gw[p, 1]
            g2 = gw[p, 2]
            if use_correction:
                c0 = C[i, 0, 0] * g0 + C[i, 0, 1] * g1 + C[i, 0, 2] * g2
                c1 = C[i, 1, 0] * g0 + C[i, 1, 1] * g1 + C[i, 1, 2] * g2
                c2 = C[i, 2, 0] * g0 + C[i, 2, 1] * g1 + C[i, 2, 2] * g2
                g0, g1, g2 = c0, c1, c2
            d0 = f * (v[j, 0] - vi0)
            d1 = f * (v[j, 1] - vi1)
            d2 = f * (v[j, 2] - vi2)
            l00 += d0 * g0
            l01 += d0 * g1
            l02 += d0 * g2
            l10 += d1 * g0
            l11 += d1 * g1
            l12 += d1 * g2
            l20 += d2 * g0
            l21 += d2 * g1
            l22 += d2 * g2
        L[i, 0, 0] = l00
        L[i, 0, 1] = l01
        L[i, 0, 2] = l02
        L[i, 1, 0] = l10
        L[i, 1, 1] = l11
        L[i, 1, 2] = l12
        L[i, 2, 0] = l20
        L[i, 2, 1] = l21
        L[i, 2, 2] = l22


@_TwoWay
def forces(x, v, m, rho, c_sound, h, sig, R, start, jlist, w, gw, C, use_correction,
           av_alpha, av_beta, as_n, w_dp, acc, power_av, power_as):
    # as_n: integer exponent n of f_ij = (W/W(dp))^n; 0 switches the artificial stress off
    """Acceleration of every particle [mm/s^2] from stress, viscosity and artificial stress.

    a_i = sum_j m_j [ sig_i C_i / rho_i^2 + sig_j C_j / rho_j^2
                      - Pi_ij I + f_ij^n (R_i + R_j) ] . grad_i W_ij

    (Libersky et al. 1993; Monaghan 1992 viscosity Pi_ij; Gray, Monaghan & Swift 2001
    artificial stress R with f_ij = W(r_ij) / W(dp)). Each pair term is antisymmetric, so
    linear momentum is conserved. Also returns per particle, for the energy balance
    [mJ/s]: ``power_av`` the viscous dissipation rate (>= 0) and ``power_as`` the power the
    artificial-stress forces deliver to the particles (half of each pair's to each).
    """
    n = x.shape[0]
    for i in nb.prange(n):
        a0 = 0.0
        a1 = 0.0
        a2 = 0.0
        pav = 0.0
        pas = 0.0
        ri2 = 1.0 / (rho[i] * rho[i])
        # A_i = sig_i C_i / rho_i^2 (the "own" tensor), reused for every neighbour
        if use_correction:
            A00 = (sig[i, 0, 0] * C[i, 0, 0] + sig[i, 0, 1] * C[i, 1, 0] + sig[i, 0, 2] * C[i, 2, 0]) * ri2
            A01 = (sig[i, 0, 0] * C[i, 0, 1] + sig[i, 0, 1] * C[i, 1, 1] + sig[i, 0, 2] * C[i, 2, 1]) * ri2
            A02 = (sig[i, 0, 0] * C[i, 0, 2] + sig[i, 0, 1] * C[i, 1, 2] + sig[i, 0, 2] * C[i, 2, 2]) * ri2
            A10 = (sig[i, 1, 0] * C[i, 0, 0] + sig[i, 1, 1] * C[i, 1, 0] + sig[i, 1, 2] * C[i, 2, 0]) * ri2
            A11 = (sig[i, 1, 0] * C[i, 0, 1] + sig[i, 1, 1] * C[i, 1, 1] + sig[i, 1, 2] * C[i, 2, 1]) * ri2
            A12 = (sig[i, 1, 0] * C[i, 0, 2] + sig[i, 1, 1] * C[i, 1, 2] + sig[i, 1, 2] * C[i, 2, 2]) * ri2
            A20 = (sig[i, 2, 0] * C[i, 0, 0] + sig[i, 2, 1] * C[i, 1, 0] + sig[i, 2, 2] * C[i, 2, 0]) * ri2
            A21 = (sig[i, 2, 0] * C[i, 0, 1] + sig[i, 2, 1] * C[i, 1, 1] + sig[i, 2, 2] * C[i, 2, 1]) * ri2
            A22 = (sig[i, 2, 0] * C[i, 0, 2] + sig[i, 2, 1] * C[i, 1, 2] + sig[i, 2, 2] * C[i, 2, 2]) * ri2
        else:
            A00 = sig[i, 0, 0] * ri2
            A01 = sig[i, 0, 1] * ri2
            A02 = sig[i, 0, 2] * ri2
            A10 = sig[i, 1, 0] * ri2
            A11 = sig[i, 1, 1] * ri2
            A12 = sig[i, 1, 2] * ri2
            A20 = sig[i, 2, 0] * ri2
            A21 = sig[i, 2, 1] * ri2
            A22 = sig[i, 2, 2] * ri2
        for p in range(start[i], start[i + 1]):
            j = jlist[p]
            g0 = gw[p, 0]
            g1 = gw[p, 1]
            g2 = gw[p, 2]
            rj2 = 1.0 / (rho[j] * rho[j])
            # sig_j C_j / rho_j^2 . g  and  sig_i C_i / rho_i^2 . g
            t0 = A00 * g0 + A01 * g1 + A02 * g2
            t1 = A10 * g0 + A11 * g1 + A12 * g2
            t2 = A20 * g0 + A21 * g1 + A22 * g2
            if use_correction:
                h0 = C[j, 0, 0] * g0 + C[j, 0, 1] * g1 + C[j, 0, 2] * g2
                h1 = C[j, 1, 0] * g0 + C[j, 1, 1] * g1 + C[j, 1, 2] * g2
                h2 = C[j, 2, 0] * g0 + C[j, 2, 1] * g1 + C[j, 2, 2] * g2
            else:
                h0 = g0
                h1 = g1
                h2 = g2
            t0 += (sig[j, 0, 0] * h0 + sig[j, 0, 1] * h1 + sig[j, 0, 2] * h2) * rj2
            t1 += (sig[j, 1, 0] * h0 + sig[j, 1, 1] * h1 + sig[j, 1, 2] * h2) * rj2
            t2 += (sig[j, 2, 0] * h0 + sig[j, 2, 1] * h1 + sig[j, 2, 2] * h2) * rj2
            vx = v[i, 0] - v[j, 0]
            vy = v[i, 1] - v[j, 1]
            vz = v[i, 2] - v[j, 2]
            if av_alpha > 0.0 or av_beta > 0.0:
                pi_ij = monaghan_viscosity(x[i, 0] - x[j, 0], x[i, 1] - x[j, 1], x[i, 2] - x[j, 2],
                                           vx, vy, vz, h, 0.5 * (c_sound[i] + c_sound[j]),
                                           0.5 * (rho[i] + rho[j]), av_alpha, av_beta)
                if pi_ij != 0.0:
                    t0 -= pi_ij * g0
                    t1 -= pi_ij * g1
                    t2 -= pi_ij * g2
                    # pair power m_i m_j Pi_ij v_ij . grad W, half attributed to i
                    pav += 0.5 * m[i] * m[j] * pi_ij * (vx * g0 + vy * g1 + vz * g2)
            if as_n > 0:
                fr = w[p] / w_dp
                fn = fr
                for _ in range(as_n - 1):
                    fn *= fr
                u0 = fn * ((R[i, 0, 0] + R[j, 0, 0]) * g0 + (R[i, 0, 1] + R[j, 0, 1]) * g1
                           + (R[i, 0, 2] + R[j, 0, 2]) * g2)
                u1 = fn * ((R[i, 1, 0] + R[j, 1, 0]) * g0 + (R[i, 1, 1] + R[j, 1, 1]) * g1
                           + (R[i, 1, 2] + R[j, 1, 2]) * g2)
                u2 = fn * ((R[i, 2, 0] + R[j, 2, 0]) * g0 + (R[i, 2, 1] + R[j, 2, 1]) * g1
                           + (R[i, 2, 2] + R[j, 2, 2]) * g2)
                t0 += u0
                t1 += u1
                t2 += u2
                pas += 0.5 * m[i] * m[j] * (vx * u0 + vy * u1 + vz * u2)
            a0 += m[j] * t0
            a1 += m[j] * t1
            a2 += m[j] * t2
        acc[i, 0] = a0
        acc[i, 1] = a1
        acc[i, 2] = a2
        power_av[i] = pav
        power_as[i] = pas


@_TwoWay
def artificial_stress(sig, rho, eps, R):
    """Gray-Monaghan-Swift artificial stress of every particle (see pair_physics)."""
    n = sig.shape[0]
    for i in nb.prange(n):
        # no principal stress > 0 <=> -sigma positive semi-definite (Sylvester, on the
        # principal minors): R = 0 without an eigen-decomposition
        s00 = sig[i, 0, 0]
        s11 = sig[i, 1, 1]
        s22 = sig[i, 2, 2]
        m01 = s00 * s11 - sig[i, 0, 1] * sig[i, 0, 1]
        m02 = s00 * s22 - sig[i, 0, 2] * sig[i, 0, 2]
        m12 = s11 * s22 - sig[i, 1, 2] * sig[i, 1, 2]
        det = (s00 * (s11 * s22 - sig[i, 1, 2] * sig[i, 2, 1]) - sig[i, 0, 1] * (sig[i, 1, 0] * s22 - sig[i, 1, 2] * sig[i, 2, 0])
               + sig[i, 0, 2] * (sig[i, 1, 0] * sig[i, 2, 1] - s11 * sig[i, 2, 0]))
        if s00 <= 0.0 and s11 <= 0.0 and s22 <= 0.0 and m01 >= 0.0 and m02 >= 0.0 and m12 >= 0.0 and det <= 0.0:
            for a in range(3):
                for b in range(3):
                    R[i, a, b] = 0.0
            continue
        s = np.empty((3, 3))
        out = np.empty((3, 3))
        work = np.empty((3, 3))
        for a in range(3):
            for b in range(3):
                s[a, b] = sig[i, a, b]
        artificial_stress_tensor(s, rho[i], eps, out, work)
        for a in range(3):
            for b in range(3):
                R[i, a, b] = out[a, b]


@_TwoWay
def xsph_correction(v, m, rho, start, jlist, w, eps, dv):
    """XSPH (Monaghan 1989): dv_i = eps sum_j m_j / rho_ij (v_j - v_i) W_ij, rho_ij = (rho_i + rho_j)/2."""
    n = v.shape[0]
    for i in nb.prange(n):
        s0 = 0.0
        s1 = 0.0
        s2 = 0.0
        for p in range(start[i], start[i + 1]):
            j = jlist[p]
            f = eps * m[j] * w[p] / (0.5 * (rho[i] + rho[j]))
            s0 += f * (v[j, 0] - v[i, 0])
            s1 += f * (v[j, 1] - v[i, 1])
            s2 += f * (v[j, 2] - v[i, 2])
        dv[i, 0] = s0
        dv[i, 1] = s1
        dv[i, 2] = s2

"""The per-particle bodies of the solver's loops, written once for the CPU and the GPU.

Each ``*_body(i, ...)`` does the work of particle ``i``. The CPU launchers
(:mod:`bonesph.sph.backends.cpu`) call them inside ``prange`` loops; the CUDA launchers
(:mod:`bonesph.sph.backends.cuda`) call them from thread-indexed kernels. Every function
here is a registered :func:`~bonesph.sph.retarget.device_function`, compiled for both from
this source by :func:`bonesph.sph.retarget.compiled`. Scratch 3x3 arrays are passed in
(np.empty on the CPU, cuda.local.array on the GPU): the bodies allocate nothing. The
second-order bodies are in :mod:`bonesph.sph.second_order_loops`.

Equations (Libersky et al. 1993; Randles & Libersky 1996; Monaghan 1992; Gray, Monaghan &
Swift 2001; Monaghan 1989):

- correction  C_i = M_i^-T, M_i = 1/rho_i sum_j m_j (x_j - x_i) (x) grad_i W_ij
- velocity gradient  L_i = 1/rho_i sum_j m_j (v_j - v_i) (x) C_i grad_i W_ij
- acceleration  a_i = sum_j m_j [sig_i C_i/rho_i^2 + sig_j C_j/rho_j^2 - Pi_ij I
  + f_ij^n (R_i + R_j)] . grad_i W_ij
- XSPH  dv_i = eps sum_j m_j / rho_ij (v_j - v_i) W_ij
- nonlocal plastic strain  kbar_i = sum_j a_ij V_j k_j / sum_j a_ij V_j over i and its
  neighbours of the same material, a_ij = (1 - r_ij^2 / R^2)^2 for r_ij < R (the bell
  weight of Bazant & Jirasek 2002, J Eng Mech 128:1119)

A neighbour row stores, per pair, j, W_ij and the gradient factor F_ij = (dW/dr)/r, not
the gradient itself: grad_i W_ij = F_ij (x_i - x_j) is formed in the pair loops from the
positions they read anyway (``pair_gradient``), bit for bit the vector the fill would
have stored, at a third of the pair data to write and read.
"""

from __future__ import annotations

import math

from bonesph.sph.contact import contact_force_point
from bonesph.sph.kernels import kernel_pair
from bonesph.sph.pair_physics import (
    artificial_stress_tensor,
    correction_inverse,
    reconstructed_approach,
    viscosity_of_approach,
)
from bonesph.sph.retarget import device_function

__all__ = ["cell_coords", "scan_neighbours", "count_body", "fill_body", "scan_neighbours_var", "count_var_body",
           "fill_var_body", "store_pair_values", "kernel_row", "kernel_row_var", "fill_candidates_body",
           "pair_gradient",
           "store3x3", "correction_body", "velocity_gradient_body", "gradient_body", "stress_term_body", "forces_body",
           "forces_half_body", "own_stress_term", "pair_force", "pair_stabilisation", "artificial_stress_body",
           "xsph_body", "split_body", "stress_power_body", "kick_body", "drift_body", "finish_body", "catch_body", "contact_body",
           "nonlocal_body", "nonlocal_swap_body"]


@device_function
def cell_coords(x, lo, cell_size, ncell, i):
    """Cell (cx, cy, cz) of particle i (clamped to the grid)."""
    cx = min(int((x[i, 0] - lo[0]) / cell_size[0]), ncell[0] - 1)
    cy = min(int((x[i, 1] - lo[1]) / cell_size[1]), ncell[1] - 1)
    cz = min(int((x[i, 2] - lo[2]) / cell_size[2]), ncell[2] - 1)
    return cx, cy, cz


@device_function
def scan_neighbours(i, x, lo, cell_size, ncell, order, cell_start, r2max, start, jlist):
    """The particles within sqrt(r2max) of particle i, self excluded, from the cell list:
    returns how many; when ``jlist`` is not empty they are also written to it from slot
    ``start`` on, in the cells' order."""
    cx, cy, cz = cell_coords(x, lo, cell_size, ncell, i)
    write = jlist.shape[0] > 0
    c = 0
    for dz in range(-1, 2):
        z = cz + dz
        if z < 0 or z >= ncell[2]:
            continue
        for dy in range(-1, 2):
            y = cy + dy
            if y < 0 or y >= ncell[1]:
                continue
            row = (z * ncell[1] + y) * ncell[0]
            xa = max(cx - 1, 0)
            xb = min(cx + 1, ncell[0] - 1)
            # cells x-1 .. x+1 of a row are contiguous in the sorted order
            for p in range(cell_start[row + xa], cell_start[row + xb + 1]):
                j = order[p]
                if j == i:
                    continue
                d0 = x[i, 0] - x[j, 0]
                d1 = x[i, 1] - x[j, 1]
                d2 = x[i, 2] - x[j, 2]
                if d0 * d0 + d1 * d1 + d2 * d2 < r2max:
                    if write:
                        jlist[start + c] = j
                    c += 1
    return c


@device_function
def count_body(i, x, lo, cell_size, ncell, order, cell_start, r2max):
    """Number of particles within sqrt(r2max) of particle i, self excluded."""
    return scan_neighbours(i, x, lo, cell_size, ncell, order, cell_start, r2max, 0, order[:0])


@device_function
def store_pair_values(i, j, p, x, kernel, inv_h, w, fw):
    """w[p] = W(r_ij) and fw[p] = F_ij at 1 / inv_h, r_ij from the positions (the compact
    fills' slot p)."""
    d0 = x[i, 0] - x[j, 0]
    d1 = x[i, 1] - x[j, 1]
    d2 = x[i, 2] - x[j, 2]
    wv, f = kernel_pair(kernel, math.sqrt(d0 * d0 + d1 * d1 + d2 * d2), inv_h)
    w[p] = wv
    fw[p] = f


@device_function
def scan_neighbours_var(i, x, lo, cell_size, ncell, order, cell_start, hs, pad, reach, cell_hmax, start, jlist):
    """scan_neighbours for particles of different smoothing lengths (multi-resolution
    models): the particles j with |x_i - x_j| < h_i + h_j + pad (the pair's support
    2 h_ij, h_ij = (h_i + h_j) / 2, plus pad), self excluded; returns how many, and
    writes them from slot ``start`` when ``jlist`` is not empty. The cells are those
    within ``reach`` cells of i's own (the cell edge is the smallest particles' support,
    so a large particle's neighbours lie further out); a cell is skipped when its box
    lies beyond h_i + cell_hmax[c] + pad of x_i, cell_hmax[c] its largest h, so a small
    particle away from the large ones reads about the 27 cells of the uniform search."""
    cx, cy, cz = cell_coords(x, lo, cell_size, ncell, i)
    write = jlist.shape[0] > 0
    hi = hs[i]
    xi0 = x[i, 0]
    xi1 = x[i, 1]
    xi2 = x[i, 2]
    c = 0
    for z in range(max(cz - reach, 0), min(cz + reach + 1, ncell[2])):
        gz = max(lo[2] + z * cell_size[2] - xi2, xi2 - lo[2] - (z + 1) * cell_size[2], 0.0)
        for y in range(max(cy - reach, 0), min(cy + reach + 1, ncell[1])):
            gy = max(lo[1] + y * cell_size[1] - xi1, xi1 - lo[1] - (y + 1) * cell_size[1], 0.0)
            row = (z * ncell[1] + y) * ncell[0]
            for xc in range(max(cx - reach, 0), min(cx + reach + 1, ncell[0])):
                cell = row + xc
                gx = max(lo[0] + xc * cell_size[0] - xi0, xi0 - lo[0] - (xc + 1) * cell_size[0], 0.0)
                bound = hi + cell_hmax[cell] + pad
                if gx * gx + gy * gy + gz * gz >= bound * bound:
                    continue
                for p in range(cell_start[cell], cell_start[cell + 1]):
                    j = order[p]
                    if j == i:
                        continue
                    d0 = xi0 - x[j, 0]
                    d1 = xi1 - x[j, 1]
                    d2 = xi2 - x[j, 2]
                    r = hi + hs[j] + pad
                    if d0 * d0 + d1 * d1 + d2 * d2 < r * r:
                        if write:
                            jlist[start + c] = j
                        c += 1
    return c


@device_function
def count_var_body(i, x, lo, cell_size, ncell, order, cell_start, hs, pad, reach, cell_hmax):
    """Number of particles within h_i + h_j + pad of particle i (scan_neighbours_var)."""
    return scan_neighbours_var(i, x, lo, cell_size, ncell, order, cell_start, hs, pad, reach, cell_hmax, 0,
                               order[:0])


@device_function
def fill_var_body(i, x, lo, cell_size, ncell, order, cell_start, hs, pad, reach, cell_hmax, kernel, with_values,
                  rows, jlist, w, fw):
    """fill_body for particles of different smoothing lengths: the neighbours of i within
    h_i + h_j + pad, and with ``with_values`` W(r_ij, h_ij) and its gradient factor at
    the pair's mean smoothing length h_ij = (h_i + h_j) / 2 (symmetric in i, j, so the
    pair forces stay equal and opposite)."""
    a = rows[i, 0]
    m = scan_neighbours_var(i, x, lo, cell_size, ncell, order, cell_start, hs, pad, reach, cell_hmax, a, jlist)
    if with_values:
        for p in range(a, a + m):
            j = jlist[p]
            store_pair_values(i, j, p, x, kernel, 2.0 / (hs[i] + hs[j]), w, fw)


@device_function
def fill_body(i, x, lo, cell_size, ncell, order, cell_start, r2max, h, kernel, with_values, rows, jlist, w, fw):
    """Neighbours of i, and when ``with_values`` their W and gradient factor F_ij =
    (dW/dr)/r (grad_i W_ij = F_ij (x_i - x_j)), into its row from rows[i, 0] (counted by
    count_body). Verlet candidates need only the indices."""
    a = rows[i, 0]
    m = scan_neighbours(i, x, lo, cell_size, ncell, order, cell_start, r2max, a, jlist)
    if with_values:
        for p in range(a, a + m):
            store_pair_values(i, jlist[p], p, x, kernel, 1.0 / h, w, fw)


@device_function
def kernel_row(kernel, r2s, m, inv_h, with_w, fs, ws):
    """fs[k] = F(r_k) (and ws[k] = W(r_k) when with_w) for the first m squared distances
    r2s[k]: a loop over contiguous scratch with no branch (kernel_pair selects its piece;
    the branches on kernel and with_w are the same for every k), which the compiler
    vectorises: the square roots and divisions run several lanes at once."""
    for k in range(m):
        wv, f = kernel_pair(kernel, math.sqrt(r2s[k]), inv_h)
        fs[k] = f
        if with_w:
            ws[k] = wv


@device_function
def kernel_row_var(kernel, r2s, m, inv_hs, with_w, fs, ws):
    """kernel_row with a smoothing length per entry: fs[k] = F(r_k, 1 / inv_hs[k]) (and
    ws[k] the kernel), the same branch-free loop over contiguous scratch."""
    for k in range(m):
        wv, f = kernel_pair(kernel, math.sqrt(r2s[k]), inv_hs[k])
        fs[k] = f
        if with_w:
            ws[k] = wv


@device_function
def fill_candidates_body(i, x, crows, cj, r2max, h, hs, kernel, with_w, rows, jlist, w, fw, r2s, fs, ws, ihs, cuts):
    """The candidates of i (a Verlet list: row crows[i] of cj) within the support, with
    the gradient factor F_ij and, when ``with_w``, W_ij, into the same slots of the pair
    arrays: the row starts where its candidates start, and rows[i] = (start, end) is set
    here. No pass counts the pairs first; the rows keep gaps (a quarter of the
    candidates lie beyond the support) that no loop reads. Only the artificial stress and
    XSPH read W; without them ``w`` is not written (8 of the 20 bytes a pair).

    Three loops over the row, with scratch r2s, fs, ws as long as the longest row: the
    squared distances (gathers of x_j), the kernel on them (kernel_row, vectorised: 20.6
    -> 15.4 ms per 100,000 particles on one thread), and the compaction. The compaction
    has no branch on the distance: every candidate is written at the row's next free
    slot, which advances only for a candidate inside, so a candidate's values land at its
    own slot or before it, never past the row (the branch on each candidate cost 31
    against 25 ms per 100,000 particles)."""
    a = crows[i, 0]
    m = crows[i, 1] - a
    # x_i in locals: the stores might alias x, so x[i] would be reloaded per candidate
    xi0 = x[i, 0]
    xi1 = x[i, 1]
    xi2 = x[i, 2]
    for k in range(m):
        j = cj[a + k]
        d0 = xi0 - x[j, 0]
        d1 = xi1 - x[j, 1]
        d2 = xi2 - x[j, 2]
        r2s[k] = d0 * d0 + d1 * d1 + d2 * d2
    if hs.shape[0] == 0:  # one smoothing length (every model but a multi-resolution one)
        kernel_row(kernel, r2s, m, 1.0 / h, with_w, fs, ws)
        for k in range(m):
            cuts[k] = r2max
    else:  # the pair's support 2 h_ij = h_i + h_j and kernel at h_ij (fill_var_body)
        hi = hs[i]
        for k in range(m):
            s = hi + hs[cj[a + k]]
            ihs[k] = 2.0 / s
            cuts[k] = s * s
        kernel_row_var(kernel, r2s, m, ihs, with_w, fs, ws)
    p_out = a
    for k in range(m):
        jlist[p_out] = cj[a + k]
        fw[p_out] = fs[k]
        if with_w:  # the same for every pair of a run: predicted
            w[p_out] = ws[k]
        p_out += 1 if r2s[k] < cuts[k] else 0
    rows[i, 0] = a
    rows[i, 1] = p_out


@device_function
def pair_gradient(i, j, p, x, fw):
    """grad_i W_ij = F_ij (x_i - x_j) of the pair in row slot p, as a 3-tuple: the same
    product the fill would have stored, so the same bits."""
    f = fw[p]
    return f * (x[i, 0] - x[j, 0]), f * (x[i, 1] - x[j, 1]), f * (x[i, 2] - x[j, 2])


@device_function
def store3x3(A, i, a00, a01, a02, a10, a11, a12, a20, a21, a22):
    """A[i] = [[a00, a01, a02], [a10, a11, a12], [a20, a21, a22]]."""
    A[i, 0, 0], A[i, 0, 1], A[i, 0, 2] = a00, a01, a02
    A[i, 1, 0], A[i, 1, 1], A[i, 1, 2] = a10, a11, a12
    A[i, 2, 0], A[i, 2, 1], A[i, 2, 2] = a20, a21, a22


@device_function
def correction_body(i, x, m, rho, rows, jlist, fw, det_min, s_min, C, active, Mt, out, S, Q):
    """C_i (pseudo-inverse where M_i is singular); active[i] = 1 for a full inverse."""
    for a in range(3):
        for b in range(3):
            Mt[a, b] = 0.0 * x[i, 0]
    for p in range(rows[i, 0], rows[i, 1]):
        j = jlist[p]
        vj = m[j] / rho[i]
        g = pair_gradient(i, j, p, x, fw)
        for a in range(3):
            dxa = vj * (x[j, a] - x[i, a])
            for b in range(3):
                Mt[b, a] += dxa * g[b]  # transposed: Mt = M^T
    active[i] = correction_inverse(Mt, det_min, s_min, out, S, Q)
    for a in range(3):
        for b in range(3):
            C[i, a, b] = out[a, b]


@device_function
def velocity_gradient_body(i, x, v, m, rho, rows, jlist, fw, C, use_correction, L):
    """L_i = 1/rho_i sum_j m_j (v_j - v_i) (x) C_i grad_i W_ij [1/s]."""
    l00 = l01 = l02 = l10 = l11 = l12 = l20 = l21 = l22 = 0.0 * v[i, 0]
    vi0 = v[i, 0]
    vi1 = v[i, 1]
    vi2 = v[i, 2]
    for p in range(rows[i, 0], rows[i, 1]):
        j = jlist[p]
        f = m[j] / rho[i]
        g0, g1, g2 = pair_gradient(i, j, p, x, fw)
        if use_correction:
            c0 = C[i, 0, 0] * g0 + C[i, 0, 1] * g1 + C[i, 0, 2] * g2
            c1 = C[i, 1, 0] * g0 + C[i, 1, 1] * g1 + C[i, 1, 2] * g2
            c2 = C[i, 2, 0] * g0 + C[i, 2, 1] * g1 + C[i, 2, 2] * g2
            g0 = c0
            g1 = c1
            g2 = c2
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
    store3x3(L, i, l00, l01, l02, l10, l11, l12, l20, l21, l22)


@device_function
def gradient_body(i, x, v, m, rho, rows, jlist, fw, use_correction, det_min, s_min, C, active, L, Mt, out, S, Q):
    """Correction matrix and corrected velocity gradient of particle i in one neighbour pass.

    C_i depends only on i's own neighbourhood, and the corrected gradient is the raw one
    times C_i^T: L_i = [1/rho_i sum_j m_j (v_j - v_i) (x) grad_i W_ij] C_i^T, so both come
    from the same sums (equal to correction_body followed by velocity_gradient_body).

    Per pair, with q = x_i - x_j and the pair's weight g = (m_j/rho_i) F_ij q (its volume
    times grad_i W_ij): L_raw += (v_j - v_i) (x) g and M^T[b, a] -= q_a g_b, since
    x_j - x_i = -q. Folding m_j/rho_i into g once costs a third fewer operations than
    scaling both differences by it (the pass is bound by scalar floating-point work).
    M = -sum_j c q (x) q is symmetric for a radial kernel (g is parallel to q), so six
    sums suffice: 15 running sums with the velocity gradient's, against 18. Measured at
    100k particles (benchmarks/loop_times.py): 10.6 -> 8.3 ms, 2.7x -> 2.1x the pass
    without the correction; the likely reason, inferred from the timing and not read from
    the assembly, is that 15 sums fit x86-64's 16 vector registers where 18 spilled.
    """
    l00 = l01 = l02 = l10 = l11 = l12 = l20 = l21 = l22 = 0.0 * v[i, 0]
    # the symmetric M accumulated in scalars (registers), written to Mt after the pass
    t00 = t01 = t02 = t11 = t12 = t22 = 0.0 * x[i, 0]
    vi0 = v[i, 0]
    vi1 = v[i, 1]
    vi2 = v[i, 2]
    xi0 = x[i, 0]
    xi1 = x[i, 1]
    xi2 = x[i, 2]
    for p in range(rows[i, 0], rows[i, 1]):
        j = jlist[p]
        c = m[j] / rho[i] * fw[p]
        q0 = xi0 - x[j, 0]
        q1 = xi1 - x[j, 1]
        q2 = xi2 - x[j, 2]
        g0 = c * q0
        g1 = c * q1
        g2 = c * q2
        d0 = v[j, 0] - vi0
        d1 = v[j, 1] - vi1
        d2 = v[j, 2] - vi2
        l00 += d0 * g0
        l01 += d0 * g1
        l02 += d0 * g2
        l10 += d1 * g0
        l11 += d1 * g1
        l12 += d1 * g2
        l20 += d2 * g0
        l21 += d2 * g1
        l22 += d2 * g2
        if use_correction:
            t00 -= q0 * g0
            t01 -= q0 * g1
            t02 -= q0 * g2
            t11 -= q1 * g1
            t12 -= q1 * g2
            t22 -= q2 * g2
    if use_correction:
        Mt[0, 0] = t00
        Mt[0, 1] = t01
        Mt[0, 2] = t02
        Mt[1, 0] = t01
        Mt[1, 1] = t11
        Mt[1, 2] = t12
        Mt[2, 0] = t02
        Mt[2, 1] = t12
        Mt[2, 2] = t22
        active[i] = correction_inverse(Mt, det_min, s_min, out, S, Q)
        for a in range(3):
            for b in range(3):
                C[i, a, b] = out[a, b]
        L[i, 0, 0] = l00 * out[0, 0] + l01 * out[0, 1] + l02 * out[0, 2]
        L[i, 0, 1] = l00 * out[1, 0] + l01 * out[1, 1] + l02 * out[1, 2]
        L[i, 0, 2] = l00 * out[2, 0] + l01 * out[2, 1] + l02 * out[2, 2]
        L[i, 1, 0] = l10 * out[0, 0] + l11 * out[0, 1] + l12 * out[0, 2]
        L[i, 1, 1] = l10 * out[1, 0] + l11 * out[1, 1] + l12 * out[1, 2]
        L[i, 1, 2] = l10 * out[2, 0] + l11 * out[2, 1] + l12 * out[2, 2]
        L[i, 2, 0] = l20 * out[0, 0] + l21 * out[0, 1] + l22 * out[0, 2]
        L[i, 2, 1] = l20 * out[1, 0] + l21 * out[1, 1] + l22 * out[1, 2]
        L[i, 2, 2] = l20 * out[2, 0] + l21 * out[2, 1] + l22 * out[2, 2]
    else:
        L[i, 0, 0] = l00
        L[i, 0, 1] = l01
        L[i, 0, 2] = l02
        L[i, 1, 0] = l10
        L[i, 1, 1] = l11
        L[i, 1, 2] = l12
        L[i, 2, 0] = l20
        L[i, 2, 1] = l21
        L[i, 2, 2] = l22


@device_function
def stress_term_body(i, sig, C, rho, use_correction, B):
    """B_i = sigma_i C_i / rho_i^2 (C_i = I without correction): the particle's own factor
    in the momentum equation, computed once per particle instead of once per pair."""
    ri2 = 1.0 / (rho[i] * rho[i])
    for a in range(3):
        for b in range(3):
            if use_correction:
                B[i, a, b] = (sig[i, a, 0] * C[i, 0, b] + sig[i, a, 1] * C[i, 1, b] + sig[i, a, 2] * C[i, 2, b]) * ri2
            else:
                B[i, a, b] = sig[i, a, b] * ri2


@device_function
def own_stress_term(i, B):
    """B_i as a 9-tuple (row by row), read once per neighbour row: inside the pair loop the
    compiler cannot keep B[i] in registers (the loop's stores into the accumulator might
    alias it), so pair_force takes it as values."""
    return (B[i, 0, 0], B[i, 0, 1], B[i, 0, 2], B[i, 1, 0], B[i, 1, 1], B[i, 1, 2], B[i, 2, 0], B[i, 2, 1], B[i, 2, 2])


@device_function
def pair_stabilisation(i, j, p, g0, g1, g2, x, v, m, rho, c_sound, hs, R, w, av_alpha, av_beta, as_n, w_dp, L,
                       av_recon):
    """The stabilisation terms of pair (i, j) in the momentum sum of i, with (g0, g1, g2)
    = grad_i W_ij: (s0, s1, s2) to add to the bracket [...] . grad_i W_ij (-Pi_ij grad W
    + f^n (R_i + R_j) grad W), and the pair's viscous and artificial-stress powers, half
    of each to i [mJ/s]. With av_recon > 0 the viscosity acts on the approach less its
    linear part (pair_physics.reconstructed_approach, L the velocity gradients). hs: the
    particles' smoothing lengths; the viscosity reads the pair's mean h_ij (for one h,
    0.5 (h + h) is h exactly)."""
    s0 = 0.0 * x[i, 0]
    s1 = 0.0 * x[i, 0]
    s2 = 0.0 * x[i, 0]
    pav = 0.0 * x[i, 0]
    pas = 0.0 * x[i, 0]
    vx = v[i, 0] - v[j, 0]
    vy = v[i, 1] - v[j, 1]
    vz = v[i, 2] - v[j, 2]
    if av_alpha > 0.0 or av_beta > 0.0:
        dx = x[i, 0] - x[j, 0]
        dy = x[i, 1] - x[j, 1]
        dz = x[i, 2] - x[j, 2]
        vr = vx * dx + vy * dy + vz * dz
        if av_recon > 0.0 and vr < 0.0:
            vr = reconstructed_approach(i, j, dx, dy, dz, vr, L)
        pi_ij = viscosity_of_approach(vr, dx * dx + dy * dy + dz * dz, 0.5 * (hs[i] + hs[j]),
                                      0.5 * (c_sound[i] + c_sound[j]),
                                      0.5 * (rho[i] + rho[j]), av_alpha, av_beta)
        s0 -= pi_ij * g0
        s1 -= pi_ij * g1
        s2 -= pi_ij * g2
        # pair dissipation m_i m_j Pi_ij v_ij . grad W, half to i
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
        s0 += u0
        s1 += u1
        s2 += u2
        pas += 0.5 * m[i] * m[j] * (vx * u0 + vy * u1 + vz * u2)
    return s0, s1, s2, pav, pas


@device_function
def pair_force(i, j, p, bi, x, v, m, rho, c_sound, hs, B, R, w, fw, av_alpha, av_beta, as_n, w_dp, L, av_recon):
    """The momentum term of pair (i, j): t = [B_i + B_j - Pi_ij I + f_ij^n (R_i + R_j)] .
    grad_i W_ij with B = sigma C / rho^2 (stress_term_body), so that i gets m_j t and j
    gets -m_i t (every factor in the bracket is symmetric in i, j and grad_j W_ji =
    -grad_i W_ij, exactly in floating point); and the pair's viscous and artificial-stress
    powers, the half that goes to each of i and j [mJ/s]. Returns (t0, t1, t2, pav, pas)."""
    g0, g1, g2 = pair_gradient(i, j, p, x, fw)
    t0 = (bi[0] + B[j, 0, 0]) * g0 + (bi[1] + B[j, 0, 1]) * g1 + (bi[2] + B[j, 0, 2]) * g2
    t1 = (bi[3] + B[j, 1, 0]) * g0 + (bi[4] + B[j, 1, 1]) * g1 + (bi[5] + B[j, 1, 2]) * g2
    t2 = (bi[6] + B[j, 2, 0]) * g0 + (bi[7] + B[j, 2, 1]) * g1 + (bi[8] + B[j, 2, 2]) * g2
    dav = 0.0 * t0
    das = 0.0 * t0
    if av_alpha > 0.0 or av_beta > 0.0 or as_n > 0:
        s0, s1, s2, dav, das = pair_stabilisation(i, j, p, g0, g1, g2, x, v, m, rho, c_sound, hs, R, w, av_alpha,
                                                  av_beta, as_n, w_dp, L, av_recon)
        t0 += s0
        t1 += s1
        t2 += s2
    return t0, t1, t2, dav, das


@device_function
def forces_body(i, x, v, m, rho, c_sound, hs, B, R, rows, jlist, w, fw, av_alpha, av_beta, as_n, w_dp, acc,
                power_av, power_as, L, av_recon):
    """Acceleration of particle i [mm/s^2] over its full neighbour row:
    a_i = sum_j m_j [B_i + B_j - Pi_ij I + f_ij^n (R_i + R_j)] . grad_i W_ij (pair_force);
    power_av[i] viscous dissipation rate and power_as[i] artificial-stress power (half of
    each pair's) [mJ/s]."""
    a0 = 0.0 * x[i, 0]
    a1 = 0.0 * x[i, 0]
    a2 = 0.0 * x[i, 0]
    pav = 0.0 * x[i, 0]
    pas = 0.0 * x[i, 0]
    bi = own_stress_term(i, B)
    for p in range(rows[i, 0], rows[i, 1]):
        j = jlist[p]
        t0, t1, t2, dav, das = pair_force(i, j, p, bi, x, v, m, rho, c_sound, hs, B, R, w, fw, av_alpha, av_beta,
                                          as_n, w_dp, L, av_recon)
        a0 += m[j] * t0
        a1 += m[j] * t1
        a2 += m[j] * t2
        pav += dav
        pas += das
    acc[i, 0] = a0
    acc[i, 1] = a1
    acc[i, 2] = a2
    power_av[i] = pav
    power_as[i] = pas


@device_function
def forces_half_body(i, x, v, m, rho, c_sound, hs, B, R, rows, jlist, w, fw, av_alpha, av_beta, as_n, w_dp, P, L,
                     av_recon):
    """The pairs (i, j > i) of i's row, each evaluated once (pair_force) and applied to both
    particles (Newton's third law): m_j t added to P[i, 0:3], -m_i t to P[j, 0:3], and the
    pair's half-powers to P[:, 3] (viscous) and P[:, 4] (artificial stress) of both. P
    (n, 5) is an accumulator no other running loop writes rows i or j of; over all i it
    equals forces_body's acc, power_av, power_as up to the order of summation. Half the
    pair evaluations of forces_body (CPU; on the GPU the full rows need no atomics)."""
    a0 = 0.0
    a1 = 0.0
    a2 = 0.0
    pav = 0.0
    pas = 0.0
    mi = m[i]
    bi = own_stress_term(i, B)
    for p in range(rows[i, 0], rows[i, 1]):
        j = jlist[p]
        if j < i:
            continue
        t0, t1, t2, dav, das = pair_force(i, j, p, bi, x, v, m, rho, c_sound, hs, B, R, w, fw, av_alpha, av_beta,
                                          as_n, w_dp, L, av_recon)
        mj = m[j]
        a0 += mj * t0
        a1 += mj * t1
        a2 += mj * t2
        pav += dav
        pas += das
        P[j, 0] -= mi * t0
        P[j, 1] -= mi * t1
        P[j, 2] -= mi * t2
        P[j, 3] += dav
        if as_n > 0:  # the same for every pair of a run: predicted
            P[j, 4] += das
    P[i, 0] += a0
    P[i, 1] += a1
    P[i, 2] += a2
    P[i, 3] += pav
    P[i, 4] += pas


@device_function
def artificial_stress_body(i, sig, rho, eps, R, s, out, Q):
    """R_i of Gray, Monaghan & Swift (2001); zero without an eigen-decomposition when no
    principal stress is tensile (-sigma positive semi-definite, Sylvester's test)."""
    s00 = sig[i, 0, 0]
    s11 = sig[i, 1, 1]
    s22 = sig[i, 2, 2]
    m01 = s00 * s11 - sig[i, 0, 1] * sig[i, 0, 1]
    m02 = s00 * s22 - sig[i, 0, 2] * sig[i, 0, 2]
    m12 = s11 * s22 - sig[i, 1, 2] * sig[i, 1, 2]
    det = (s00 * (s11 * s22 - sig[i, 1, 2] * sig[i, 2, 1])
           - sig[i, 0, 1] * (sig[i, 1, 0] * s22 - sig[i, 1, 2] * sig[i, 2, 0])
           + sig[i, 0, 2] * (sig[i, 1, 0] * sig[i, 2, 1] - s11 * sig[i, 2, 0]))
    if s00 <= 0.0 and s11 <= 0.0 and s22 <= 0.0 and m01 >= 0.0 and m02 >= 0.0 and m12 >= 0.0 and det <= 0.0:
        for a in range(3):
            for b in range(3):
                R[i, a, b] = 0.0 * s00
        return
    for a in range(3):
        for b in range(3):
            s[a, b] = sig[i, a, b]
    artificial_stress_tensor(s, rho[i], eps, out, Q)
    for a in range(3):
        for b in range(3):
            R[i, a, b] = out[a, b]


@device_function
def split_body(i, L, D, W, sig, m, rho, dt, p0):
    """D = sym L, W = skew L; p0[i] = V_i sigma_i : D_i with V_i = m_i / rho_i^n; then
    the continuity equation rho_i <- rho_i exp(-tr D_i dt)."""
    s = 0.0 * L[i, 0, 0]
    for a in range(3):
        for b in range(3):
            d = 0.5 * (L[i, a, b] + L[i, b, a])
            D[i, a, b] = d
            W[i, a, b] = 0.5 * (L[i, a, b] - L[i, b, a])
            s += sig[i, a, b] * d
    p0[i] = m[i] / rho[i] * s
    rho[i] = rho[i] * math.exp(-(D[i, 0, 0] + D[i, 1, 1] + D[i, 2, 2]) * dt)


@device_function
def stress_power_body(i, sig, D, m, rho, diss, p1, pd):
    """p1[i] = V_i sigma_i : D_i and pd[i] = V_i diss_i with the updated volume."""
    s = 0.0 * sig[i, 0, 0]
    for a in range(3):
        for b in range(3):
            s += sig[i, a, b] * D[i, a, b]
    vol = m[i] / rho[i]
    p1[i] = vol * s
    pd[i] = vol * diss[i]


@device_function
def kick_body(i, v, acc, dt, mass, fixed, roller, pres_flag, pres_v, f_contact, ivx, ivy, ivz, damping, wall_mu,
              e_parts, f_pres):
    """Leapfrog kick of particle i with its kinematic constraints (fixed, roller
    components, prescribed velocity), and the work of the forces of a^n over the step
    with the mean velocity vbar = (v_old + v_new)/2, into e_parts[:, i]:
    (contact work rate, damping dissipation rate, kinetic energy, indenter work rate,
    prescribed-velocity work rate, wall friction dissipation rate; the indenter moves at
    (ivx, ivy, ivz)). f_pres[i] is the force holding a prescribed velocity,
    m (v_p - v_free)/dt [N].

    Wall friction (wall_mu[i] = mu > 0, a particle on rollers): the held components'
    reaction m |a_n| presses it on the wall (either way: the wall holds both), and Coulomb
    friction takes up to mu m |a_n| of the free tangential momentum change per unit time:
    the tangential velocity v_t = v_old,t + dt a_t stops if |v_t| <= mu |a_n| dt (stick),
    else shrinks by mu |a_n| dt along itself (slip)."""
    keep = 1.0 + 0.0 * dt
    mu = wall_mu[i]
    if mu > 0 and fixed[i] == 0 and pres_flag[i] == 0:
        an2 = 0.0 * dt
        vt2 = 0.0 * dt
        for a in range(3):
            if roller[i, a] != 0:
                an2 += acc[i, a] * acc[i, a]
            else:
                vf = v[i, a] + dt * acc[i, a]
                vt2 += vf * vf
        dv = mu * math.sqrt(an2) * dt
        vt = math.sqrt(vt2)
        keep = 0.0 * dt if vt <= dv else 1.0 - dv / vt
    e0 = 0.0 * dt
    e1 = 0.0 * dt
    e2 = 0.0 * dt
    e4 = 0.0 * dt
    e5 = 0.0 * dt
    for a in range(3):
        vo = v[i, a]
        vn = vo + dt * acc[i, a]
        fr = 0.0 * dt
        if fixed[i] != 0 or roller[i, a] != 0:
            vn = 0.0 * vo
        elif keep != 1.0:
            vf = vn
            vn = keep * vf
            e5 += mass[i] * (vf - vn) / dt * 0.5 * (vo + vn)  # the friction force times vbar
        if pres_flag[i] != 0:
            fr = mass[i] * (pres_v[i, a] - vn) / dt
            vn = pres_v[i, a]
        vbar = 0.5 * (vo + vn)
        v[i, a] = vn
        f_pres[i, a] = fr
        e0 += f_contact[i, a] * vbar
        e1 += damping * mass[i] * vo * vbar
        e2 += 0.5 * mass[i] * vn * vn
        e4 += fr * vbar
    e_parts[0, i] = e0
    e_parts[1, i] = e1
    e_parts[2, i] = e2
    e_parts[3, i] = f_contact[i, 0] * ivx + f_contact[i, 1] * ivy + f_contact[i, 2] * ivz
    e_parts[4, i] = e4
    e_parts[5, i] = e5


@device_function
def drift_body(i, x, v, dt):
    """x_i += dt v_i."""
    for a in range(3):
        x[i, a] += dt * v[i, a]


@device_function
def finish_body(i, acc, f_contact, mass, v, damping):
    """The last terms of a_i (stage 7): the contact force over the mass and the
    mass-proportional damping, a_i += f_contact_i / m_i - c v_i (f_contact zero without an
    indenter, c zero without damping: then a_i is unchanged)."""
    for a in range(3):
        acc[i, a] += f_contact[i, a] / mass[i] - damping * v[i, a]


@device_function
def catch_body(i, x, v, acc, mass, lo, hi, ke, held):
    """Stop particle i if it is outside the box [lo, hi] (a fragment thrown clear of the
    specimen; a NaN position is left for the solver's check to report): v = a = 0, its
    kinetic energy in ke[i] [mJ] (booked as damping dissipation), held[i] = 1."""
    outside = False
    finite = True
    for a in range(3):
        xa = x[i, a]
        if not (xa == xa) or abs(xa) > 1e300:
            finite = False
        elif xa < lo[a] or xa > hi[a]:
            outside = True
    ke[i] = 0.0
    held[i] = 0.0
    if outside and finite:
        e = 0.0
        for a in range(3):
            e += v[i, a] * v[i, a]
            v[i, a] = 0.0
            acc[i, a] = 0.0
        ke[i] = 0.5 * mass[i] * e
        held[i] = 1.0


@device_function
def xsph_body(i, v, m, rho, rows, jlist, w, eps, dv):
    """XSPH velocity correction of particle i [mm/s]."""
    s0 = 0.0 * v[i, 0]
    s1 = 0.0 * v[i, 0]
    s2 = 0.0 * v[i, 0]
    for p in range(rows[i, 0], rows[i, 1]):
        j = jlist[p]
        f = eps * m[j] * w[p] / (0.5 * (rho[i] + rho[j]))
        s0 += f * (v[j, 0] - v[i, 0])
        s1 += f * (v[j, 1] - v[i, 1])
        s2 += f * (v[j, 2] - v[i, 2])
    dv[i, 0] = s0
    dv[i, 1] = s1
    dv[i, 2] = s2


@device_function
def contact_body(i, x, v, acc, mass, dt, ivx, ivy, ivz, lx, ly, lz, offset, angle, omega, params, contact_radius,
                 stiffness, mu, v_reg, f_out, diss_out, flag_out, torque_out, out9):
    """Penalty contact with Coulomb friction on particle i (a packed indenter displaced by
    offset along its axis and (lx, ly, lz) across it, moving at (ivx, ivy, ivz) and turning
    about its axis at omega, turned by angle): the friction acts on
    the trial slip v + dt a and is capped at m |v_t| / dt (stick within the step), see
    bonesph.sph.contact. Writes the particle's contact force [N], its friction
    dissipation rate [mJ/s], 1/0 in contact and its torque on the indenter [N mm]."""
    cap = 0.0 * dt
    tx = v[i, 0]
    ty = v[i, 1]
    tz = v[i, 2]
    if dt > 0.0:
        cap = mass[i] / dt
        tx += dt * acc[i, 0]
        ty += dt * acc[i, 1]
        tz += dt * acc[i, 2]
    flag = contact_force_point(x[i, 0] - lx, x[i, 1] - ly, x[i, 2] - lz, tx, ty, tz, ivx, ivy, ivz, offset, angle,
                               omega, params, contact_radius, stiffness, mu, v_reg, cap, out9)
    f_out[i, 0] = out9[0]
    f_out[i, 1] = out9[1]
    f_out[i, 2] = out9[2]
    diss_out[i] = out9[7]
    flag_out[i] = flag
    torque_out[i] = out9[9]


@device_function
def nonlocal_body(i, x, rows, jlist, member, vol, mat, r2max, kbar):
    """kbar[i]: the nonlocal accumulated plastic strain of particle i, the bell-weighted
    average of mat[:, 0] over i and its neighbours j with member[j] != 0 (the same
    material) closer than R (r2max = R^2): sum a_ij V_j k_j / sum a_ij V_j with
    a_ij = (1 - r_ij^2 / R^2)^2 and a_ii = 1. The pair rows must reach R (R <= 2h)."""
    # k_i + sum a V (k_j - k_i) / sum a V: the same average, and exactly k_i when no
    # neighbour lies inside R (the local law bit for bit)
    ki = mat[i, 0]
    num = 0.0 * ki
    den = vol[i]
    for p in range(rows[i, 0], rows[i, 1]):
        j = jlist[p]
        if j != i and member[j] != 0:
            dx = x[i, 0] - x[j, 0]
            dy = x[i, 1] - x[j, 1]
            dz = x[i, 2] - x[j, 2]
            r2 = dx * dx + dy * dy + dz * dz
            if r2 < r2max:
                q = 1.0 - r2 / r2max
                a = q * q * vol[j]
                num += a * (mat[j, 0] - ki)
                den += a
    kbar[i] = ki + num / den


@device_function
def nonlocal_swap_body(i, mat, kbar, k_local, into):
    """Around a material update driven by the nonlocal strain: into != 0 saves the local
    k of particle i in k_local and puts kbar in its place (the law softens by kbar + dk);
    into == 0 puts back the local k plus the step's increment, k_local + (mat - kbar)
    (where kbar was the local k, the law's own result stays as it is)."""
    if into != 0:
        k_local[i] = mat[i, 0]
        mat[i, 0] = kbar[i]
    elif kbar[i] != k_local[i]:
        mat[i, 0] = k_local[i] + (mat[i, 0] - kbar[i])

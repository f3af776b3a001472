"""CPU launch loops: ``prange`` over particles around the single-source bodies of
:mod:`bonesph.sph.particle_loops` and :mod:`bonesph.sph.second_order_loops`
(``dev = bonesph.sph.retarget.compiled('cpu')``). Imported lazily by the CPU backend,
the neighbour search and the homogenisation operator.

Each loop is compiled twice, parallel and serial; models below
:data:`bonesph.sph.backends.SERIAL_BELOW` particles use the serial one.

The loops are compiled with :data:`FASTMATH`: a product followed by a sum may become one
fused multiply-add (what CUDA compilers do by default). It rounds once instead of twice,
so results move at float64 round-off (1e-15 relative, measured on the velocity
gradient), and the pair passes, which are bound by scalar floating-point throughput, do
a third fewer operations (the gradient pass: 29 -> 25 ms at 100,000 particles, one
thread). Only contraction: no reassociation, and NaN and infinity keep their meaning, so
the NaN checks and the sums' order (the same on any thread count) are untouched.
"""

from __future__ import annotations

import numba as nb
import numpy as np

from bonesph.sph.backends import SERIAL_BELOW
from bonesph.sph.retarget import compiled, retarget

#: LLVM fast-math flags of the CPU loops: fused multiply-add contraction only.
FASTMATH = {"contract"}

dev = compiled("cpu")


class _TwoWay:
    """A loop compiled twice, parallel (prange over cores) and serial; picks by size."""

    def __init__(self, fn, serial_below: int = SERIAL_BELOW):
        self.serial_below = serial_below
        self.parallel = nb.njit(parallel=True, cache=True, fastmath=FASTMATH)(fn)
        clone = retarget(fn, fn.__name__ + "_serial", fn.__qualname__ + "_serial")
        self.serial = nb.njit(parallel=False, cache=True, fastmath=FASTMATH)(clone)
        self.__doc__ = fn.__doc__
        self.__name__ = fn.__name__

    def __call__(self, first, *args):
        f = self.serial if first.shape[0] < self.serial_below else self.parallel
        return f(first, *args)


@nb.njit(cache=True)
def max_sq_displacement(x, x_ref):
    """max_i |x_i - x_ref_i|^2 [mm^2] (the Verlet lists' rebuild test), in float64."""
    worst = 0.0
    for i in range(x.shape[0]):
        d = 0.0
        for a in range(3):
            e = float(x[i, a]) - x_ref[i, a]
            d += e * e
        worst = max(worst, d)
    return worst


@nb.njit(cache=True)
def max_sq_speed(v):
    """max_i |v_i|^2 [mm^2/s^2] in float64 (the stable step's largest speed), without the
    (n, 3) temporaries of the NumPy form. NaN if any speed is NaN, as np.max gives."""
    worst = 0.0
    for i in range(v.shape[0]):
        a = np.float64(v[i, 0])
        b = np.float64(v[i, 1])
        c = np.float64(v[i, 2])
        s = a * a + b * b + c * c
        if s != s:
            return s
        worst = max(worst, s)
    return worst


@nb.njit(cache=True)
def cell_sort(x, lo, cell_size, ncell):
    """Counting sort of particles by cell: (order, cell_start)."""
    n = x.shape[0]
    nc = ncell[0] * ncell[1] * ncell[2]
    cid = np.empty(n, dtype=np.int64)
    counts = np.zeros(nc + 1, dtype=np.int64)
    for i in range(n):
        cx = min(int((x[i, 0] - lo[0]) / cell_size[0]), ncell[0] - 1)
        cy = min(int((x[i, 1] - lo[1]) / cell_size[1]), ncell[1] - 1)
        cz = min(int((x[i, 2] - lo[2]) / cell_size[2]), ncell[2] - 1)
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
    r2max = radius * radius
    for i in nb.prange(x.shape[0]):
        counts[i] = dev.count_body(i, x, lo, cell_size, ncell, order, cell_start, r2max)


@_TwoWay
def fill_neighbours(x, lo, cell_size, ncell, order, cell_start, radius, h, kernel, with_values, rows, jlist, w, fw):
    """Neighbour indices, W and the gradient factor F_ij of every particle (compact rows)."""
    r2max = radius * radius
    for i in nb.prange(x.shape[0]):
        dev.fill_body(i, x, lo, cell_size, ncell, order, cell_start, r2max, h, kernel, with_values, rows, jlist, w, fw)


@_TwoWay
def count_neighbours_var(x, lo, cell_size, ncell, order, cell_start, hs, pad, reach, cell_hmax, counts):
    """Number of particles within h_i + h_j + pad of each particle (count_var_body)."""
    for i in nb.prange(x.shape[0]):
        counts[i] = dev.count_var_body(i, x, lo, cell_size, ncell, order, cell_start, hs, pad, reach, cell_hmax)


@_TwoWay
def fill_neighbours_var(x, lo, cell_size, ncell, order, cell_start, hs, pad, reach, cell_hmax, kernel, with_values,
                        rows, jlist, w, fw):
    """Neighbours within h_i + h_j + pad, W and F at h_ij (fill_var_body; compact rows)."""
    for i in nb.prange(x.shape[0]):
        dev.fill_var_body(i, x, lo, cell_size, ncell, order, cell_start, hs, pad, reach, cell_hmax, kernel,
                          with_values, rows, jlist, w, fw)


@nb.njit(cache=True)
def cell_max_h(order, cell_start, hs):
    """The largest smoothing length of the particles in each cell of a cell_sort (0 for
    an empty cell)."""
    nc = cell_start.shape[0] - 1
    out = np.zeros(nc, dtype=np.float64)
    for c in range(nc):
        for p in range(cell_start[c], cell_start[c + 1]):
            out[c] = max(out[c], hs[order[p]])
    return out


@_TwoWay
def fill_from_candidates(x, crows, cj, radius, h, hs, kernel, with_w, rows, jlist, w, fw):
    """The current pairs with the gradient factor (and W when with_w), from the candidates,
    in the candidates' slots; sets rows (fill_candidates_body). Over blocks of 64
    particles, each with scratch as long as the longest candidate row. hs: each
    particle's smoothing length for a multi-resolution model (pairs within h_i + h_j,
    kernels at h_ij), or empty for one h (pairs within ``radius``, kernels at h)."""
    r2max = radius * radius
    n = x.shape[0]
    width = 1
    for i in range(n):
        width = max(width, crows[i, 1] - crows[i, 0])
    nblock = (n + 63) // 64
    for blk in nb.prange(nblock):
        r2s = np.empty(width, dtype=x.dtype)
        fs = np.empty(width, dtype=fw.dtype)
        ws = np.empty(width, dtype=fw.dtype)
        ihs = np.empty(width, dtype=x.dtype)
        cuts = np.empty(width, dtype=x.dtype)
        for i in range(64 * blk, min(64 * blk + 64, n)):
            dev.fill_candidates_body(i, x, crows, cj, r2max, h, hs, kernel, with_w, rows, jlist, w, fw, r2s, fs, ws,
                                     ihs, cuts)


@_TwoWay
def correction_matrices(x, m, rho, rows, jlist, fw, det_min, s_min, C, active):
    """Kernel-gradient correction C_i of every particle (see particle_loops.correction_body)."""
    for i in nb.prange(x.shape[0]):
        Mt = np.empty((3, 3))
        out = np.empty((3, 3))
        S = np.empty((3, 3))
        Q = np.empty((3, 3))
        dev.correction_body(i, x, m, rho, rows, jlist, fw, det_min, s_min, C, active, Mt, out, S, Q)


@_TwoWay
def velocity_gradient(x, v, m, rho, rows, jlist, fw, C, use_correction, L):
    """L_i = 1/rho_i sum_j m_j (v_j - v_i) (x) C_i grad_i W_ij [1/s] of every particle."""
    for i in nb.prange(x.shape[0]):
        dev.velocity_gradient_body(i, x, v, m, rho, rows, jlist, fw, C, use_correction, L)


@_TwoWay
def gradient(x, v, m, rho, rows, jlist, fw, use_correction, det_min, s_min, C, active, L):
    """Correction matrices and (corrected) velocity gradients in one pass (gradient_body),
    over blocks of 64 particles (the four scratch matrices allocated once a block)."""
    n = x.shape[0]
    nblock = (n + 63) // 64
    for blk in nb.prange(nblock):
        Mt = np.empty((3, 3))
        out = np.empty((3, 3))
        S = np.empty((3, 3))
        Q = np.empty((3, 3))
        for i in range(64 * blk, min(64 * blk + 64, n)):
            dev.gradient_body(i, x, v, m, rho, rows, jlist, fw, use_correction, det_min, s_min, C, active, L, Mt, out,
                          S, Q)


def _forces_full(x, v, m, rho, c_sound, hs, sig, R, rows, jlist, w, fw, C, use_correction, av_alpha, av_beta, as_n,
                 w_dp, acc, power_av, power_as, B, L, av_recon):
    """Full rows: B per particle, then forces_body (compiled serial, and parallel for
    neighbour lists whose index band is too wide for the half-pair loop)."""
    for i in nb.prange(x.shape[0]):
        dev.stress_term_body(i, sig, C, rho, use_correction, B)
    for i in nb.prange(x.shape[0]):
        dev.forces_body(i, x, v, m, rho, c_sound, hs, B, R, rows, jlist, w, fw, av_alpha, av_beta, as_n, w_dp, acc,
                        power_av, power_as, L, av_recon)


def _forces_half(x, v, m, rho, c_sound, hs, sig, R, rows, jlist, w, fw, C, use_correction, av_alpha, av_beta, as_n,
                 w_dp, acc, power_av, power_as, B, L, av_recon, A, nchunk):
    """Each pair once (forces_half_body), on all cores, into one float64 accumulator A (n, 5).

    The particles are split into nchunk contiguous chunks of size >= the list's index band
    (every neighbour j of i has j - i <= band), so chunk t writes only rows of chunks t and
    t + 1. Even chunks run in parallel, then odd ones: no two running chunks write the
    same row. The chunks and their order depend only on n and the band, not on the thread
    count, so the sums are the same on any number of cores.
    """
    n = x.shape[0]
    for i in nb.prange(n):
        dev.stress_term_body(i, sig, C, rho, use_correction, B)
        for k in range(5):
            A[i, k] = 0.0
    size = (n + nchunk - 1) // nchunk
    for colour in range(2):
        for k in nb.prange((nchunk - colour + 1) // 2):
            t = 2 * k + colour
            for i in range(t * size, min(t * size + size, n)):
                dev.forces_half_body(i, x, v, m, rho, c_sound, hs, B, R, rows, jlist, w, fw, av_alpha, av_beta, as_n,
                                     w_dp, A, L, av_recon)
    for i in nb.prange(n):
        acc[i, 0] = A[i, 0]
        acc[i, 1] = A[i, 1]
        acc[i, 2] = A[i, 2]
        power_av[i] = A[i, 3]
        power_as[i] = A[i, 4]


@nb.njit(parallel=True, cache=True)
def sort_rows(rows, jlist):
    """Each row of jlist in increasing order (insertion sort: rows are short and come
    from the cell list nearly sorted). A Verlet list's candidates are sorted once per
    rebuild, so every step's rows are: the half-pair force loop's test j > i is then one
    run of false and one of true per row (predicted), and the gathers of j's data go
    forward through memory."""
    for i in nb.prange(rows.shape[0]):
        a = rows[i, 0]
        for p in range(a + 1, rows[i, 1]):
            v = jlist[p]
            q = p - 1
            while q >= a and jlist[q] > v:
                jlist[q + 1] = jlist[q]
                q -= 1
            jlist[q + 1] = v


@nb.njit(parallel=True, cache=True)
def forward_band(rows, jlist):
    """max over the pairs of j - i (0 for none): how far past its own index a particle's
    neighbours reach."""
    n = rows.shape[0]
    nblock = 64
    size = (n + nblock - 1) // nblock
    best = np.zeros(nblock, dtype=np.int64)
    for blk in nb.prange(nblock):
        b = 0
        for i in range(blk * size, min(blk * size + size, n)):
            for p in range(rows[i, 0], rows[i, 1]):
                b = max(b, jlist[p] - i)
        best[blk] = b
    return best.max()


#: At most this many chunks in the half-pair force loop (each half of them runs at once).
MAX_FORCE_CHUNKS = 64


class _Forces:
    """Accelerations [mm/s^2] and stabilisation powers of every particle: first
    B = sigma C / rho^2 per particle, then the pair sums.

    Below SERIAL_BELOW particles on one thread over full rows (forces_body, the GPU's
    loop); above, each pair evaluated once and applied to both particles, on all cores
    (forces_half_body, two-colour chunks, see _forces_half): the same sums in another
    order. A list whose index band leaves fewer than two chunks (particles not ordered in
    space) runs full rows in parallel.

    h: the smoothing length, or each particle's (n,) for a multi-resolution model.

    Call: forces(x, v, m, rho, c_sound, h, sig, R, rows, jlist, w, fw, C, use_correction,
    av_alpha, av_beta, as_n, w_dp, acc, power_av, power_as, B=None, A=None, band=-1, L=None,
    av_recon=0.0), with B (n, 3, 3) and A (n, 5) float64 reusable work arrays (made when
    None), band the list's forward_band when known (a Verlet list's candidates bound it),
    and L (n, 3, 3) the velocity gradients the reconstructed viscosity reads when
    av_recon > 0 (pair_physics.reconstructed_approach; unread otherwise).
    """

    def __init__(self) -> None:
        full = _TwoWay(_forces_full)  # two compiled copies under distinct names (the disk cache)
        self.serial = full.serial
        self.full_parallel = full.parallel
        self.parallel = nb.njit(parallel=True, cache=True, fastmath=FASTMATH)(_forces_half)
        self.__doc__ = type(self).__doc__

    def chunks(self, n: int, band: int) -> int:
        """Chunks of the half-pair loop for n particles and an index band (< 2: full rows)."""
        return min(MAX_FORCE_CHUNKS, n // max(int(band), 1))

    def __call__(self, x, v, m, rho, c_sound, h, sig, R, rows, jlist, w, fw, C, use_correction, av_alpha, av_beta,
                 as_n, w_dp, acc, power_av, power_as, B=None, A=None, band=-1, L=None, av_recon=0.0):
        n = x.shape[0]
        if B is None:
            B = np.empty((n, 3, 3), dtype=sig.dtype)
        L, av_recon = _velocity_gradients(L, av_recon, x)
        hs = smoothing_lengths(h, n, x.dtype)
        args = (x, v, m, rho, c_sound, hs, sig, R, rows, jlist, w, fw, C, use_correction, av_alpha, av_beta, as_n,
                w_dp, acc, power_av, power_as, B, L, av_recon)
        if n < SERIAL_BELOW:
            return self.serial(*args)
        nchunk = self.chunks(n, forward_band(rows, jlist) if band < 0 else band)
        if nchunk < 2:
            return self.full_parallel(*args)
        if A is None or A.shape[0] != n:
            A = np.empty((n, 5))
        return self.parallel(*args, A, nchunk)


def smoothing_lengths(h, n: int, dtype) -> np.ndarray:
    """Each particle's smoothing length (n,) in the state's dtype, from one h or an (n,)
    array (the pair loops read hs[i] and hs[j]; for one h they are all the same value,
    and 0.5 (h + h) is h exactly)."""
    if np.ndim(h) == 0:
        return np.full(n, h, dtype=dtype)
    hs = np.asarray(h)
    if hs.shape != (n,):
        raise ValueError(f"h has shape {hs.shape}; give one smoothing length or one per particle ({n},)")
    return hs if hs.dtype == np.dtype(dtype) else hs.astype(dtype)


def _velocity_gradients(L, av_recon, x):
    """(L, av_recon) for the force loops. The loops read L only when av_recon > 0; with it
    off, a caller that has no L (tests, benchmarks) gets a one-particle placeholder, and
    one that has (the backend, every step) passes its own through without an allocation."""
    if av_recon > 0.0:
        if L is None or L.shape != (x.shape[0], 3, 3):
            raise ValueError("the reconstructed viscosity needs the (n, 3, 3) velocity gradients L")
        return L, float(av_recon)
    return (np.zeros((1, 3, 3), dtype=x.dtype) if L is None else L), 0.0


forces = _Forces()


def _heavy(fn):
    """_TwoWay for the second-order loops: about four times the work per particle of the
    first-order ones, so threads pay off from a quarter of the size."""
    return _TwoWay(fn, SERIAL_BELOW // 4)


@_heavy
def gradient2(x, v, m, rho, rows, jlist, fw, h, det_min, s_min, piv_min, A3, active, L):
    """Second-order correction rows A3 and corrected velocity gradients (gradient2_body).
    Over blocks of 64 particles, so the eleven scratch arrays are allocated once a block,
    not once a particle."""
    n = x.shape[0]
    nblock = (n + 63) // 64
    for blk in nb.prange(nblock):
        Am = np.empty((9, 9))
        T = np.empty((3, 9))
        P = np.empty(9)
        Lf = np.empty((9, 9))
        sc = np.empty(9)
        z = np.empty(9)
        out9 = np.empty((3, 9))
        Mt = np.empty((3, 3))
        out = np.empty((3, 3))
        S = np.empty((3, 3))
        Q = np.empty((3, 3))
        for i in range(64 * blk, min(64 * blk + 64, n)):
            dev.gradient2_body(i, x, v, m, rho, rows, jlist, fw, h, det_min, s_min, piv_min, A3, active, L,
                           Am, T, P, Lf, sc, z, out9, Mt, out, S, Q)


@_TwoWay
def pair_vectors2(x, rows, jlist, fw, h, A3, n_rows, g):
    """Second-order pair vectors g_ij of the first n_rows particles (pair_vectors2_body)."""
    for i in nb.prange(n_rows):
        P = np.empty(9)
        dev.pair_vectors2_body(i, x, rows, jlist, fw, h, A3, g, P)


def forces2(x, v, m, rho, c_sound, h, sig, R, rows, jlist, w, fw, A3, av_alpha, av_beta, as_n, w_dp, acc,
            power_av, power_as, S2=None, L=None, av_recon=0.0, hs=None):
    """Accelerations with the second-order correction: S2 = sigma A3 / rho^2 per particle
    (into ``S2`` (n, 3, 9) when given), then the pair sums (forces2_body), over blocks of
    64 particles (one scratch array each). L, av_recon: as for :data:`forces`. h: the
    basis's scale (the one gradient2 used); hs: each particle's smoothing length (the
    stabilisation's; None: h for all)."""
    if S2 is None:
        S2 = np.empty((x.shape[0], 3, 9), dtype=sig.dtype)
    L, av_recon = _velocity_gradients(L, av_recon, x)
    hs = smoothing_lengths(h if hs is None else hs, x.shape[0], x.dtype)
    _forces2(x, v, m, rho, c_sound, h, hs, sig, R, rows, jlist, w, fw, A3, av_alpha, av_beta, as_n, w_dp, acc, power_av,
             power_as, S2, L, av_recon)


@_heavy
def _forces2(x, v, m, rho, c_sound, h, hs, sig, R, rows, jlist, w, fw, A3, av_alpha, av_beta, as_n, w_dp, acc,
             power_av, power_as, S2, L, av_recon):
    """forces2's compiled loops."""
    n = x.shape[0]
    for i in nb.prange(n):
        dev.stress_term2_body(i, sig, A3, rho, S2)
    nblock = (n + 63) // 64
    for blk in nb.prange(nblock):
        P = np.empty(9)
        for i in range(64 * blk, min(64 * blk + 64, n)):
            dev.forces2_body(i, x, v, m, rho, c_sound, h, hs, S2, R, rows, jlist, w, fw, av_alpha, av_beta, as_n, w_dp,
                             acc, power_av, power_as, P, L, av_recon)


@_TwoWay
def artificial_stress(sig, rho, eps, R):
    """Gray-Monaghan-Swift artificial stress of every particle."""
    for i in nb.prange(sig.shape[0]):
        s = np.empty((3, 3))
        out = np.empty((3, 3))
        Q = np.empty((3, 3))
        dev.artificial_stress_body(i, sig, rho, eps, R, s, out, Q)


@_TwoWay
def xsph_correction(v, m, rho, rows, jlist, w, eps, dv):
    """XSPH velocity correction of every particle [mm/s]."""
    for i in nb.prange(v.shape[0]):
        dev.xsph_body(i, v, m, rho, rows, jlist, w, eps, dv)


@_TwoWay
def contact(x, v, acc, mass, dt, ivx, ivy, ivz, lx, ly, lz, offset, angle, omega, params, contact_radius, stiffness,
            mu, v_reg, f_out, diss_out, flag_out, torque_out):
    """Contact forces of a packed indenter on every particle (see contact_body)."""
    for i in nb.prange(x.shape[0]):
        out10 = np.empty(10)
        dev.contact_body(i, x, v, acc, mass, dt, ivx, ivy, ivz, lx, ly, lz, offset, angle, omega, params,
                         contact_radius, stiffness, mu, v_reg, f_out, diss_out, flag_out, torque_out, out10)


@_TwoWay
def split_gradient(L, D, W, sig, m, rho, dt, p0):
    """D, W from L; stress power before the update; density by continuity (split_body)."""
    for i in nb.prange(L.shape[0]):
        dev.split_body(i, L, D, W, sig, m, rho, dt, p0)


@_TwoWay
def stress_power(sig, D, m, rho, diss, p1, pd):
    """Stress power and plastic dissipation with the updated volumes (stress_power_body)."""
    for i in nb.prange(sig.shape[0]):
        dev.stress_power_body(i, sig, D, m, rho, diss, p1, pd)


@_TwoWay
def kick(v, acc, dt, mass, fixed, roller, pres_flag, pres_v, f_contact, ivx, ivy, ivz, damping, wall_mu, e_parts,
         f_pres):
    """Leapfrog kick with constraints (wall friction included) and the per-particle energy parts (kick_body)."""
    for i in nb.prange(v.shape[0]):
        dev.kick_body(i, v, acc, dt, mass, fixed, roller, pres_flag, pres_v, f_contact, ivx, ivy, ivz, damping,
                      wall_mu, e_parts, f_pres)


@_TwoWay
def drift(x, v, dt):
    """x += dt v (drift_body)."""
    for i in nb.prange(x.shape[0]):
        dev.drift_body(i, x, v, dt)


@_TwoWay
def finish(acc, f_contact, mass, v, damping):
    """a += f_contact / m - c v (finish_body)."""
    for i in nb.prange(acc.shape[0]):
        dev.finish_body(i, acc, f_contact, mass, v, damping)


@_TwoWay
def catch_ejecta(x, v, acc, mass, lo, hi, ke, held):
    """Stop particles outside [lo, hi] (catch_body)."""
    for i in nb.prange(x.shape[0]):
        dev.catch_body(i, x, v, acc, mass, lo, hi, ke, held)


@_TwoWay
def nonlocal_average(idx, x, rows, jlist, member, vol, mat, r2max, kbar):
    """kbar[i] for the particles i of idx: the nonlocal plastic strain (nonlocal_body)."""
    for t in nb.prange(idx.shape[0]):
        dev.nonlocal_body(idx[t], x, rows, jlist, member, vol, mat, r2max, kbar)


@_TwoWay
def nonlocal_swap(idx, mat, kbar, k_local, into):
    """The local k of idx out and kbar in (into != 0), or back with the step's increment
    (nonlocal_swap_body)."""
    for t in nb.prange(idx.shape[0]):
        dev.nonlocal_swap_body(idx[t], mat, kbar, k_local, into)

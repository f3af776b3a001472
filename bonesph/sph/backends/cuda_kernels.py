"""CUDA launch kernels: thread-indexed wrappers around the same single-source bodies the
CPU loops use (:mod:`bonesph.sph.particle_loops`, :mod:`bonesph.sph.second_order_loops`,
each material's ``stress_update_point``), ``dev = bonesph.sph.retarget.compiled('cuda')``.
Imported only by :mod:`bonesph.sph.backends.cuda`.

Under ``NUMBA_ENABLE_CUDASIM=1`` these run in Numba's CUDA simulator (tests on machines
without a GPU).
"""

from __future__ import annotations

from numba import cuda, float64

from bonesph.sph.retarget import bind, compiled, retarget
from bonesph.sph.materials.loops import scaled_point

dev = compiled("cuda")

THREADS = 128

#: Device-side sum of a 1-D array (one scalar comes back to the host).
device_sum = cuda.reduce(lambda a, b: a + b)


def blocks(n: int) -> int:
    """Grid size for n threads."""
    return max(1, (n + THREADS - 1) // THREADS)


@cuda.jit
def k_cell_ids(x, lo, cell_size, ncell, cid, counts):
    i = cuda.grid(1)
    if i < x.shape[0]:
        cx = min(int((x[i, 0] - lo[0]) / cell_size[0]), ncell[0] - 1)
        cy = min(int((x[i, 1] - lo[1]) / cell_size[1]), ncell[1] - 1)
        cz = min(int((x[i, 2] - lo[2]) / cell_size[2]), ncell[2] - 1)
        c = (cz * ncell[1] + cy) * ncell[0] + cx
        cid[i] = c
        cuda.atomic.add(counts, c + 1, 1)


@cuda.jit
def k_place(cid, cursor, order):
    i = cuda.grid(1)
    if i < cid.shape[0]:
        p = cuda.atomic.add(cursor, cid[i], 1)
        order[p] = i


@cuda.jit
def k_count(x, lo, cell_size, ncell, order, cell_start, r2max, counts):
    i = cuda.grid(1)
    if i < x.shape[0]:
        counts[i] = dev.count_body(i, x, lo, cell_size, ncell, order, cell_start, r2max)


@cuda.jit
def k_fill(x, lo, cell_size, ncell, order, cell_start, r2max, h, kernel, with_values, rows, jlist, w, fw):
    i = cuda.grid(1)
    if i < x.shape[0]:
        dev.fill_body(i, x, lo, cell_size, ncell, order, cell_start, r2max, h, kernel, with_values, rows, jlist, w, fw)


@cuda.jit
def k_count_var(x, lo, cell_size, ncell, order, cell_start, hs, pad, reach, cell_hmax, counts):
    i = cuda.grid(1)
    if i < x.shape[0]:
        counts[i] = dev.count_var_body(i, x, lo, cell_size, ncell, order, cell_start, hs, pad, reach, cell_hmax)


@cuda.jit
def k_fill_var(x, lo, cell_size, ncell, order, cell_start, hs, pad, reach, cell_hmax, kernel, with_values, rows,
               jlist, w, fw):
    i = cuda.grid(1)
    if i < x.shape[0]:
        dev.fill_var_body(i, x, lo, cell_size, ncell, order, cell_start, hs, pad, reach, cell_hmax, kernel,
                          with_values, rows, jlist, w, fw)


@cuda.jit
def k_gradient(x, v, m, rho, rows, jlist, fw, use_correction, det_min, s_min, C, active, L):
    i = cuda.grid(1)
    if i < x.shape[0]:
        Mt = cuda.local.array((3, 3), float64)
        out = cuda.local.array((3, 3), float64)
        S = cuda.local.array((3, 3), float64)
        Q = cuda.local.array((3, 3), float64)
        dev.gradient_body(i, x, v, m, rho, rows, jlist, fw, use_correction, det_min, s_min, C, active, L, Mt, out, S, Q)


@cuda.jit
def k_stress_term(sig, C, rho, use_correction, B):
    i = cuda.grid(1)
    if i < sig.shape[0]:
        dev.stress_term_body(i, sig, C, rho, use_correction, B)


@cuda.jit
def k_forces(x, v, m, rho, c_sound, hs, B, R, rows, jlist, w, fw, av_alpha, av_beta, as_n, w_dp, acc, power_av,
             power_as, L, av_recon):
    i = cuda.grid(1)
    if i < x.shape[0]:
        dev.forces_body(i, x, v, m, rho, c_sound, hs, B, R, rows, jlist, w, fw, av_alpha, av_beta, as_n, w_dp, acc,
                        power_av, power_as, L, av_recon)


@cuda.jit
def k_gradient2(x, v, m, rho, rows, jlist, fw, h, det_min, s_min, piv_min, A3, active, L):
    i = cuda.grid(1)
    if i < x.shape[0]:
        Am = cuda.local.array((9, 9), float64)
        T = cuda.local.array((3, 9), float64)
        P = cuda.local.array(9, float64)
        Lf = cuda.local.array((9, 9), float64)
        sc = cuda.local.array(9, float64)
        z = cuda.local.array(9, float64)
        out9 = cuda.local.array((3, 9), float64)
        Mt = cuda.local.array((3, 3), float64)
        out = cuda.local.array((3, 3), float64)
        S = cuda.local.array((3, 3), float64)
        Q = cuda.local.array((3, 3), float64)
        dev.gradient2_body(i, x, v, m, rho, rows, jlist, fw, h, det_min, s_min, piv_min, A3, active, L,
                       Am, T, P, Lf, sc, z, out9, Mt, out, S, Q)


@cuda.jit
def k_stress_term2(sig, A3, rho, S2):
    i = cuda.grid(1)
    if i < sig.shape[0]:
        dev.stress_term2_body(i, sig, A3, rho, S2)


@cuda.jit
def k_forces2(x, v, m, rho, c_sound, h, hs, S2, R, rows, jlist, w, fw, av_alpha, av_beta, as_n, w_dp, acc,
              power_av, power_as, L, av_recon):
    i = cuda.grid(1)
    if i < x.shape[0]:
        P = cuda.local.array(9, float64)
        dev.forces2_body(i, x, v, m, rho, c_sound, h, hs, S2, R, rows, jlist, w, fw, av_alpha, av_beta, as_n, w_dp, acc,
                         power_av, power_as, P, L, av_recon)


@cuda.jit
def k_artificial_stress(sig, rho, eps, R):
    i = cuda.grid(1)
    if i < sig.shape[0]:
        s = cuda.local.array((3, 3), float64)
        out = cuda.local.array((3, 3), float64)
        Q = cuda.local.array((3, 3), float64)
        dev.artificial_stress_body(i, sig, rho, eps, R, s, out, Q)


@cuda.jit
def k_contact(x, v, acc, mass, dt, ivx, ivy, ivz, lx, ly, lz, offset, angle, omega, params, contact_radius, stiffness,
              mu, v_reg, f_out, diss_out, flag_out, torque_out):
    i = cuda.grid(1)
    if i < x.shape[0]:
        out10 = cuda.local.array(10, float64)
        dev.contact_body(i, x, v, acc, mass, dt, ivx, ivy, ivz, lx, ly, lz, offset, angle, omega, params,
                         contact_radius, stiffness, mu, v_reg, f_out, diss_out, flag_out, torque_out, out10)


@cuda.jit
def k_kick(v, acc, dt, mass, fixed, roller, pres_flag, pres_v, f_contact, ivx, ivy, ivz, damping, wall_mu, e_parts,
             f_pres):
    i = cuda.grid(1)
    if i < v.shape[0]:
        dev.kick_body(i, v, acc, dt, mass, fixed, roller, pres_flag, pres_v, f_contact, ivx, ivy, ivz, damping,
                      wall_mu, e_parts, f_pres)


@cuda.jit
def k_drift(x, v, dt):
    i = cuda.grid(1)
    if i < x.shape[0]:
        dev.drift_body(i, x, v, dt)


@cuda.jit
def k_catch(x, v, acc, mass, lo, hi, ke, held):
    i = cuda.grid(1)
    if i < x.shape[0]:
        dev.catch_body(i, x, v, acc, mass, lo, hi, ke, held)


@cuda.jit
def k_split_l(L, D, W, sig, m, rho, dt, p0):
    i = cuda.grid(1)
    if i < L.shape[0]:
        dev.split_body(i, L, D, W, sig, m, rho, dt, p0)


@cuda.jit
def k_stress_power(sig, D, m, rho, diss, p1, pd):
    i = cuda.grid(1)
    if i < sig.shape[0]:
        dev.stress_power_body(i, sig, D, m, rho, diss, p1, pd)


@cuda.jit
def k_nonlocal(idx, x, rows, jlist, member, vol, mat, r2max, kbar):
    t = cuda.grid(1)
    if t < idx.shape[0]:
        dev.nonlocal_body(idx[t], x, rows, jlist, member, vol, mat, r2max, kbar)


@cuda.jit
def k_nonlocal_swap(idx, mat, kbar, k_local, into):
    t = cuda.grid(1)
    if t < idx.shape[0]:
        dev.nonlocal_swap_body(idx[t], mat, kbar, k_local, into)


@cuda.jit
def k_add_contact_damping(acc, f, mass, v, damping):
    i = cuda.grid(1)
    if i < acc.shape[0]:
        dev.finish_body(i, acc, f, mass, v, damping)


_MATERIAL_KERNELS: dict = {}


# Placeholder of the material kernel's source, bound per material module by
# material_kernel (bonesph.sph.retarget.retarget) to its stress update device function.
_point = None


def _material_kernel_src(sig, D, W, dt, state, p, idx, diss, scale, strain):
    j = cuda.grid(1)
    if j < idx.shape[0]:
        i = idx[j]
        diss[i] = _point(sig[i], D[i], W[i], dt, state[i], p, scale[i], strain[i])


def material_kernel(module):
    """The CUDA kernel applying ``module.stress_update_point`` to an index set (built
    once per material module and cached)."""
    key = module.__name__
    if key not in _MATERIAL_KERNELS:
        name = "material_kernel_" + key.rsplit(".", 1)[-1]
        point = cuda.jit(device=True)(bind(module.stress_update_point, "cuda"))
        scaled = cuda.jit(device=True)(scaled_point(point, "scaled_" + name))
        _MATERIAL_KERNELS[key] = cuda.jit(retarget(_material_kernel_src, name, name, _point=scaled))
    return _MATERIAL_KERNELS[key]

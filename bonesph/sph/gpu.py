"""The solver step on a CUDA device: the same sequence and the same physics functions as
:func:`bonesph.sph.solver.step`, with the state held in device memory.

Supported on the GPU: every material module, fixed / roller / prescribed-velocity sets,
revolved indenters (flat, cone, any revolved profile), viscosity, artificial stress,
damping, the kernel correction. Not (yet): XSPH and general SDF indenters (they raise).
Neighbour search: cell ids, counting and placement on the device; the two prefix sums
(cells, then neighbour counts) on the host.

    gs = GpuSolver(model, state)     # uploads
    for _ in range(n): gs.step()
    gs.download(state)               # back into the host State
"""

from __future__ import annotations

import numpy as np

from bonesph.sph.model import Model, State
from bonesph.sph.solver import SolverError, book_kick, stable_step_for

__all__ = ["GpuSolver"]


class GpuSolver:
    """Advance a :class:`State` on the GPU.

    Args:
        model: the frozen model (copied to the device once).
        state: the initial state (accelerations already computed, as from
            :func:`bonesph.sph.solver.initial_state`).
    """

    def __init__(self, model: Model, state: State) -> None:
        from numba import cuda

        from bonesph.sph import _cuda

        s = model.settings
        if s.xsph_eps > 0:
            raise SolverError("XSPH is not implemented on the GPU yet; set xsph_eps = 0 or run on the CPU")
        ind = model.loading.indenter
        if ind is not None and not hasattr(ind, "pack"):
            raise SolverError("general SDF indenters run on the CPU only; use a revolved indenter on the GPU")
        self.cuda = cuda
        self.k = _cuda
        self.m = model
        n = model.n
        self.n = n
        d = cuda.to_device
        self.mass = d(model.mass)
        self.c_sound = d(model.c_sound)
        from bonesph.sph.solver import constraint_arrays

        fixed, roller, pres, pres_v = constraint_arrays(model)
        self.fixed, self.roller, self.pres, self.pres_v = d(fixed), d(roller), d(pres), d(pres_v)
        self.mats = [(b.module, d(np.ascontiguousarray(b.packed)), d(b.idx)) for b in model.materials]
        self.params = d(np.ascontiguousarray(ind.pack(), dtype=np.float64)) if ind is not None else None
        self.host = state
        self.x = d(state.x)
        self.v = d(state.v)
        self.rho = d(state.rho)
        self.sig = d(state.sig)
        self.mat = d(state.mat)
        self.acc = d(state.acc)
        self.f_contact = d(np.ascontiguousarray(state.f_contact, dtype=np.float64))
        z3 = lambda: cuda.device_array((n, 3, 3))  # noqa: E731
        self.L, self.D, self.W, self.R = z3(), z3(), z3(), cuda.to_device(np.zeros((n, 3, 3)))
        from bonesph.sph.solver import _second_order

        self.second_order = _second_order(model.settings)
        # the correction and the particle's stress factor: 3 x 3 (first order) or 3 x 9
        # (second order: rows of A^-1, and sigma A3 / rho^2)
        width = 9 if self.second_order else 3
        self.C, self.B = cuda.device_array((n, 3, width)), cuda.device_array((n, 3, width))
        self.active = cuda.device_array(n)
        self.e_parts = cuda.device_array((5, n))
        self.f_pres = cuda.device_array((n, 3))
        self.p0, self.p1, self.pd = cuda.device_array(n), cuda.device_array(n), cuda.device_array(n)
        self.diss = cuda.to_device(np.zeros(n))
        self.pav, self.pas = cuda.device_array(n), cuda.device_array(n)
        self.fdiss = cuda.device_array(n)
        self.flag = cuda.device_array(n, np.int64)
        self.ke_held, self.held = cuda.device_array(n), cuda.device_array(n)  # catch_ejecta

    # ------------------------------------------------------------------ neighbours
    def _neighbours(self):
        cuda, k, n = self.cuda, self.k, self.n
        h = self.m.h
        radius = 2.0 * h
        x = self.x.copy_to_host()
        lo = x.min(axis=0) - 1e-9
        ncell = np.maximum(((x.max(axis=0) - lo) / radius).astype(np.int64) + 1, 1)
        cell_size = np.maximum((x.max(axis=0) - lo) / ncell + 1e-12, radius)
        nc = int(np.prod(ncell))
        d_lo, d_cs, d_nc = cuda.to_device(lo), cuda.to_device(cell_size), cuda.to_device(ncell)
        cid = cuda.device_array(n, np.int64)
        counts = cuda.to_device(np.zeros(nc + 1, np.int64))
        bl = k.blocks(n)
        k.k_cell_ids[bl, k.THREADS](self.x, d_lo, d_cs, d_nc, cid, counts)
        cell_start_h = np.cumsum(counts.copy_to_host())
        cell_start = cuda.to_device(cell_start_h)
        cursor = cuda.to_device(cell_start_h[:-1].copy())
        order = cuda.device_array(n, np.int64)
        k.k_place[bl, k.THREADS](cid, cursor, order)
        nb_counts = cuda.device_array(n, np.int64)
        k.k_count[bl, k.THREADS](self.x, d_lo, d_cs, d_nc, order, cell_start, radius * radius, nb_counts)
        c = nb_counts.copy_to_host()
        if c.max(initial=0) > 200:
            raise SolverError(f"neighbour overflow on the GPU: {int(c.max())} neighbours (limit 200)")
        from bonesph.sph.neighbours import compact_rows

        rows_h = compact_rows(c)
        npairs = int(rows_h[-1, 1]) if n else 0
        rows = cuda.to_device(rows_h)
        jlist = cuda.device_array(max(npairs, 1), np.int32)
        w = cuda.device_array(max(npairs, 1))
        fw = cuda.device_array(max(npairs, 1))
        from bonesph.sph.kernels import KERNEL_IDS

        k.k_fill[bl, k.THREADS](self.x, d_lo, d_cs, d_nc, order, cell_start, radius * radius, h,
                                KERNEL_IDS[self.m.settings.kernel], True, rows, jlist, w, fw)
        return rows, jlist, w, fw, npairs

    # ------------------------------------------------------------------ one step
    def stable_dt(self) -> float:
        """The stable step for the device velocities (solver.stable_step_for)."""
        v = self.v.copy_to_host()
        vmax = float(np.sqrt((v**2).sum(axis=1).max())) if self.n else 0.0
        return stable_step_for(self.m, vmax)

    def step(self, dt: float | None = None) -> None:
        """One leapfrog step, as :func:`bonesph.sph.solver.step`."""
        k, n, m, st = self.k, self.n, self.m, self.host
        s = m.settings
        lo = m.loading
        dt_stable = self.stable_dt()
        if dt is None:
            dt = dt_stable
        elif dt > dt_stable * (1 + 1e-9):
            raise SolverError(f"time step {dt:.3e} s is above the stable limit {dt_stable:.3e} s")
        bl = k.blocks(n)
        # kick (energy of the forces of a^n with the step's mean velocity) and drift
        k.k_kick[bl, k.THREADS](self.v, self.acc, dt, self.mass, self.fixed, self.roller, self.pres, self.pres_v,
                                self.f_contact, st.indenter_speed, s.damping_per_s, self.e_parts, self.f_pres)
        book_kick(m, st, [k.device_sum(self.e_parts[r]) for r in range(5)], dt, self.f_pres.copy_to_host)
        e = st.energy
        k.k_drift[bl, k.THREADS](self.x, self.v, dt)
        if lo.indenter is not None:
            st.indenter_speed = lo.indenter_velocity(st.t + 0.5 * dt, st.indenter_offset_mm)
            st.indenter_offset_mm += dt * st.indenter_speed
        rows, jlist, w, fw, npairs = self._neighbours()
        self.last_pairs = npairs
        # velocity gradient, density, stress
        if self.second_order:
            k.k_gradient2[bl, k.THREADS](self.x, self.v, self.mass, self.rho, rows, jlist, fw, m.h,
                                         s.correction_det_min, s.correction_min_singular, s.correction_min_pivot,
                                         self.C, self.active, self.L)
        else:
            k.k_gradient[bl, k.THREADS](self.x, self.v, self.mass, self.rho, rows, jlist, fw, s.kernel_correction,
                                        s.correction_det_min, s.correction_min_singular, self.C, self.active, self.L)
        k.k_split_l[bl, k.THREADS](self.L, self.D, self.W, self.sig, self.mass, self.rho, dt, self.p0)
        p0 = float(k.device_sum(self.p0))
        # p0 used rho^n in the volume, as on the CPU; the density is updated in k_split_l
        for module, packed, idx in self.mats:
            mk = k.material_kernel(module)
            mk[k.blocks(idx.shape[0]), k.THREADS](self.sig, self.D, self.W, dt, self.mat, packed, idx, self.diss)
        k.k_stress_power[bl, k.THREADS](self.sig, self.D, self.mass, self.rho, self.diss, self.p1, self.pd)
        e["internal"] += 0.5 * (p0 + float(k.device_sum(self.p1))) * dt
        e["plastic_dissipation"] += float(k.device_sum(self.pd))
        # forces
        if s.artificial_stress_eps > 0:
            k.k_artificial_stress[bl, k.THREADS](self.sig, self.rho, s.artificial_stress_eps, self.R)
        as_n = int(s.artificial_stress_n) if s.artificial_stress_eps > 0 else 0
        if self.second_order:
            k.k_stress_term2[bl, k.THREADS](self.sig, self.C, self.rho, self.B)
            k.k_forces2[bl, k.THREADS](self.x, self.v, self.mass, self.rho, self.c_sound, m.h, self.B, self.R,
                                       rows, jlist, w, fw, s.av_alpha, s.av_beta, as_n, m.w_dp, self.acc, self.pav,
                                       self.pas)
        else:
            k.k_stress_term[bl, k.THREADS](self.sig, self.C, self.rho, s.kernel_correction, self.B)
            k.k_forces[bl, k.THREADS](self.x, self.v, self.mass, self.rho, self.c_sound, m.h, self.B, self.R, rows,
                                      jlist, w, fw, s.av_alpha, s.av_beta, as_n, m.w_dp, self.acc, self.pav, self.pas)
        e["viscous_dissipation"] += float(k.device_sum(self.pav)) * dt
        e["artificial_stress_work"] += float(k.device_sum(self.pas)) * dt
        if lo.indenter is not None:
            from bonesph.sph.contact import DEFAULT_V_REG_FRACTION

            k.k_contact[bl, k.THREADS](self.x, self.v, self.acc, self.mass, dt, st.indenter_speed,
                                       st.indenter_offset_mm, self.params, lo.contact_radius_mm,
                                       lo.contact_stiffness_n_per_mm, lo.friction_coefficient,
                                       DEFAULT_V_REG_FRACTION * abs(st.indenter_speed), self.f_contact, self.fdiss,
                                       self.flag)
            f = self.f_contact.copy_to_host()
            st.indenter_force_n = float(f.sum(axis=0) @ np.asarray(lo.indenter.axis))
            st.n_contact = int(self.flag.copy_to_host().sum())
            e["friction_dissipation"] += float(k.device_sum(self.fdiss)) * dt
        k.k_add_contact_damping[bl, k.THREADS](self.acc, self.f_contact, self.mass, self.v, s.damping_per_s)
        st.t += dt
        st.step += 1
        st.dt = dt

    def catch_ejecta(self, lo: np.ndarray, hi: np.ndarray) -> tuple[int, float]:
        """Stop particles outside [lo, hi] on the device (the CPU's catch_body);
        returns (how many are held, their kinetic energy taken [mJ])."""
        cuda, k = self.cuda, self.k
        k.k_catch[k.blocks(self.n), k.THREADS](self.x, self.v, self.acc, self.mass, cuda.to_device(lo),
                                               cuda.to_device(hi), self.ke_held, self.held)
        return int(round(float(k.device_sum(self.held)))), float(k.device_sum(self.ke_held))

    def download(self, state: State | None = None) -> State:
        """Copy the device state into ``state`` (default: the one given at construction)."""
        st = state or self.host
        st.x[:] = self.x.copy_to_host()
        st.v[:] = self.v.copy_to_host()
        st.rho[:] = self.rho.copy_to_host()
        st.sig[:] = self.sig.copy_to_host()
        st.mat[:] = self.mat.copy_to_host()
        st.acc[:] = self.acc.copy_to_host()
        st.f_contact = self.f_contact.copy_to_host()
        return st

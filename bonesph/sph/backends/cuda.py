"""The CUDA backend: the step's stages as thread-indexed kernels
(:mod:`bonesph.sph.backends.cuda_kernels`) on arrays held in device memory. The stage
interface is listed in :mod:`bonesph.sph.backends`; the step that calls it is
:func:`bonesph.sph.step.advance`, the same as on the CPU.

Supported on the GPU: every material module (nonlocal softening included), fixed / roller / prescribed-velocity sets,
revolved indenters (flat, cone, any revolved profile), viscosity, artificial stress,
damping, the kernel correction of either order. Not (yet): XSPH and general SDF
indenters (they raise). Neighbour search: cell ids, counting and placement on the
device; the two prefix sums (cells, then neighbour counts) on the host.

Memory: the device holds the state's arrays from construction (:meth:`upload`) on;
:meth:`download` copies them into the host state and marks them read-only, so an edit
there raises instead of being lost (:meth:`bonesph.sph.step.Stepper.edit` hands them
back writable and the next step uploads them).
"""

from __future__ import annotations

import numpy as np

from bonesph.sph.backends import member_mask
from bonesph.sph.model import Model, State, nonlocal_radius
from bonesph.sph.solver import SolverError

__all__ = ["CudaBackend"]

#: The state arrays the device holds.
_ARRAYS = ("x", "v", "rho", "sig", "mat", "acc")


class CudaBackend:
    """Launchers and memory of one CUDA device (see :mod:`bonesph.sph.backends`)."""

    device = "cuda"

    def __init__(self, model: Model, state: State) -> None:
        from numba import cuda

        from bonesph.sph.backends import cuda_kernels

        s = model.settings
        if s.xsph_eps > 0:
            raise SolverError("XSPH is not implemented on the GPU yet; set xsph_eps = 0 or run on the CPU")
        if model.loading.indenter is not None and model.indenter_params is None:
            raise SolverError("general SDF indenters run on the CPU only; use a revolved indenter on the GPU")
        self.cuda = cuda
        self.k = cuda_kernels
        self.m = model
        n = self.n = model.n
        d = cuda.to_device
        self.mass = d(model.mass)
        self.stress_scale = d(np.ascontiguousarray(model.stress_scale, dtype=np.float64))
        self.strain_scale = d(np.ascontiguousarray(model.strain_scale, dtype=np.float64))
        self.c_sound = d(model.c_sound)
        self.hs = d(model.smoothing_lengths(np.float64))
        c = model.constraints
        self.fixed, self.roller, self.pres, self.pres_v = (d(c.fixed), d(c.roller), d(c.prescribed),
                                                           d(c.prescribed_velocity))
        self.wall_mu = d(c.wall_mu)
        self.mats = [(b.module, d(np.ascontiguousarray(b.packed)), d(b.idx), nonlocal_radius(b)) for b in model.materials]
        if any(m[3] > 0 for m in self.mats):  # nonlocal softening: its neighbours, volumes and work arrays
            self.members = {k: d(member_mask(n, b.idx)) for k, b in enumerate(model.materials)
                            if nonlocal_radius(b) > 0}
            self.volume0 = d(np.ascontiguousarray(model.volume0, dtype=np.float64))
            self.kbar, self.k_local = cuda.device_array(n, state.mat.dtype), cuda.device_array(n, state.mat.dtype)
        self.params = d(model.indenter_params) if model.indenter_params is not None else None
        self.second_order = s.second_order
        self.upload(state)
        z3 = lambda: cuda.device_array((n, 3, 3))  # noqa: E731
        self.L, self.D, self.W, self.R = z3(), z3(), z3(), cuda.to_device(np.zeros((n, 3, 3)))
        # the correction and the particle's stress factor: 3 x 3 (first order) or 3 x 9
        # (second order: rows of A^-1, and sigma A3 / rho^2)
        width = 9 if self.second_order else 3
        self.C, self.B = cuda.device_array((n, 3, width)), cuda.device_array((n, 3, width))
        self.active = cuda.device_array(n)
        self.e_parts = cuda.device_array((6, n))
        self.f_pres = cuda.device_array((n, 3))
        self.p0, self.p1, self.pd = cuda.device_array(n), cuda.device_array(n), cuda.device_array(n)
        self.diss = cuda.to_device(np.zeros(n))
        self.torque = cuda.to_device(np.zeros(n))
        self.pav, self.pas = cuda.device_array(n), cuda.device_array(n)
        self.fdiss = cuda.device_array(n)
        self.flag = cuda.device_array(n, np.int64)
        self.ke_held, self.held = cuda.device_array(n), cuda.device_array(n)  # catch_ejecta
        self.last_pairs = 0

    # ------------------------------------------------------------------ memory
    def upload(self, st: State) -> None:
        """Copy the host state's arrays to the device, which owns them from here on (the
        host's copies become read-only)."""
        d = self.cuda.to_device
        for name in _ARRAYS:
            host = getattr(st, name)
            setattr(self, name, d(np.ascontiguousarray(host)))
            host.flags.writeable = False
        self.f_contact = d(np.ascontiguousarray(st.f_contact, dtype=np.float64))

    def download(self, st: State) -> None:
        """Copy the device arrays into the host state, read-only there."""
        for name in _ARRAYS:
            host = getattr(st, name)
            host.flags.writeable = True
            host[:] = getattr(self, name).copy_to_host()
            host.flags.writeable = False
        st.f_contact = self.f_contact.copy_to_host()

    def _bl(self) -> int:
        return self.k.blocks(self.n)

    # ------------------------------------------------------------------ stages
    def max_sq_speed(self, st: State) -> float:
        v = self.v.copy_to_host()
        return float((v**2).sum(axis=1).max()) if self.n else 0.0

    def kick(self, st: State, dt: float) -> list:
        k, s = self.k, self.m.settings
        k.k_kick[self._bl(), k.THREADS](self.v, self.acc, dt, self.mass, self.fixed, self.roller, self.pres,
                                        self.pres_v, self.f_contact, *(float(c) for c in st.indenter_velocity_mm_s),
                                        s.damping_per_s, self.wall_mu,
                                        self.e_parts, self.f_pres)
        return [k.device_sum(self.e_parts[r]) for r in range(6)]

    def prescribed_force(self) -> np.ndarray:
        return self.f_pres.copy_to_host()

    def drift(self, st: State, dt: float) -> None:
        self.k.k_drift[self._bl(), self.k.THREADS](self.x, self.v, dt)

    def neighbours(self, st: State):
        """Cell list and the pairs' kernel values on the device: (rows, j, w, fw). A
        multi-resolution model's cells are its smallest pair's support, each particle
        scanning its own reach over them (scan_neighbours_var)."""
        from bonesph.sph.backends import cpu_loops
        from bonesph.sph.kernels import KERNEL_IDS
        from bonesph.sph.neighbours import compact_rows

        cuda, k, n, m = self.cuda, self.k, self.n, self.m
        hs = m.smoothing_lengths(np.float64)
        edge = 2.0 * (float(hs.min()) if m.multi_resolution else m.h)
        x = self.x.copy_to_host()
        lo = x.min(axis=0) - 1e-9
        ncell = np.maximum(((x.max(axis=0) - lo) / edge).astype(np.int64) + 1, 1)
        cell_size = np.maximum((x.max(axis=0) - lo) / ncell + 1e-12, edge)
        nc = int(np.prod(ncell))
        d_lo, d_cs, d_nc = cuda.to_device(lo), cuda.to_device(cell_size), cuda.to_device(ncell)
        cid = cuda.device_array(n, np.int64)
        counts = cuda.to_device(np.zeros(nc + 1, np.int64))
        bl = self._bl()
        k.k_cell_ids[bl, k.THREADS](self.x, d_lo, d_cs, d_nc, cid, counts)
        cell_start_h = np.cumsum(counts.copy_to_host())
        cell_start = cuda.to_device(cell_start_h)
        cursor = cuda.to_device(cell_start_h[:-1].copy())
        order = cuda.device_array(n, np.int64)
        k.k_place[bl, k.THREADS](cid, cursor, order)
        nb_counts = cuda.device_array(n, np.int64)
        grid = (self.x, d_lo, d_cs, d_nc, order, cell_start)
        if m.multi_resolution:
            reach = int(np.ceil(2.0 * float(hs.max()) / float(cell_size.min())))
            var = (self.hs, 0.0, reach, cuda.to_device(cpu_loops.cell_max_h(order.copy_to_host(), cell_start_h, hs)))
            k.k_count_var[bl, k.THREADS](*grid, *var, nb_counts)
        else:
            k.k_count[bl, k.THREADS](*grid, edge * edge, nb_counts)
        c = nb_counts.copy_to_host()
        if c.max(initial=0) > 200:
            raise SolverError(f"neighbour overflow on the GPU: {int(c.max())} neighbours (limit 200)")
        rows_h = compact_rows(c)
        npairs = int(rows_h[-1, 1]) if n else 0
        rows = cuda.to_device(rows_h)
        jlist = cuda.device_array(max(npairs, 1), np.int32)
        w = cuda.device_array(max(npairs, 1))
        fw = cuda.device_array(max(npairs, 1))
        kern = KERNEL_IDS[m.settings.kernel]
        if m.multi_resolution:
            k.k_fill_var[bl, k.THREADS](*grid, *var, kern, True, rows, jlist, w, fw)
        else:
            k.k_fill[bl, k.THREADS](*grid, edge * edge, m.h, kern, True, rows, jlist, w, fw)
        self.last_pairs = npairs
        self.pairs = (rows, jlist, w, fw)
        return self.pairs

    def correction(self, st: State, pairs) -> None:
        """The rest state's accelerations are computed on the CPU (make_stepper)."""
        raise SolverError("the rest state's accelerations are computed on the CPU; pass a state to the stepper")

    def gradient(self, st: State, pairs) -> None:
        k, m, s = self.k, self.m, self.m.settings
        rows, jlist, _, fw = pairs
        if self.second_order:
            k.k_gradient2[self._bl(), k.THREADS](self.x, self.v, self.mass, self.rho, rows, jlist, fw, m.h,
                                                 s.correction_det_min, s.correction_min_singular,
                                                 s.correction_min_pivot, self.C, self.active, self.L)
        else:
            k.k_gradient[self._bl(), k.THREADS](self.x, self.v, self.mass, self.rho, rows, jlist, fw,
                                                s.kernel_correction, s.correction_det_min,
                                                s.correction_min_singular, self.C, self.active, self.L)

    def split(self, st: State, dt: float) -> float:
        k = self.k
        k.k_split_l[self._bl(), k.THREADS](self.L, self.D, self.W, self.sig, self.mass, self.rho, dt, self.p0)
        return float(k.device_sum(self.p0))

    def update_materials(self, st: State, dt: float) -> None:
        k = self.k
        for b, (module, packed, idx, radius) in enumerate(self.mats):
            grid = k.blocks(idx.shape[0])
            if radius > 0:  # the law softens by the nonlocal strain (softened_von_mises docstring)
                rows, jlist, _, _ = self.pairs
                k.k_nonlocal[grid, k.THREADS](idx, self.x, rows, jlist, self.members[b], self.volume0, self.mat,
                                              radius * radius, self.kbar)
                k.k_nonlocal_swap[grid, k.THREADS](idx, self.mat, self.kbar, self.k_local, 1)
            k.material_kernel(module)[grid, k.THREADS](self.sig, self.D, self.W, dt, self.mat, packed, idx, self.diss,
                                                       self.stress_scale, self.strain_scale)
            if radius > 0:
                k.k_nonlocal_swap[grid, k.THREADS](idx, self.mat, self.kbar, self.k_local, 0)

    def stress_power(self, st: State) -> tuple[float, float]:
        k = self.k
        k.k_stress_power[self._bl(), k.THREADS](self.sig, self.D, self.mass, self.rho, self.diss, self.p1, self.pd)
        return float(k.device_sum(self.p1)), float(k.device_sum(self.pd))

    def forces(self, st: State, pairs) -> tuple[float, float]:
        k, m, s, bl = self.k, self.m, self.m.settings, self._bl()
        rows, jlist, w, fw = pairs
        if s.artificial_stress_eps > 0:
            k.k_artificial_stress[bl, k.THREADS](self.sig, self.rho, s.artificial_stress_eps, self.R)
        as_n = int(s.artificial_stress_n) if s.artificial_stress_eps > 0 else 0
        recon = 1.0 if s.av_reconstruct else 0.0
        if self.second_order:
            k.k_stress_term2[bl, k.THREADS](self.sig, self.C, self.rho, self.B)
            k.k_forces2[bl, k.THREADS](self.x, self.v, self.mass, self.rho, self.c_sound, m.h, self.hs, self.B, self.R,
                                       rows, jlist, w, fw, s.av_alpha, s.av_beta, as_n, m.w_dp, self.acc, self.pav,
                                       self.pas, self.L, recon)
        else:
            k.k_stress_term[bl, k.THREADS](self.sig, self.C, self.rho, s.kernel_correction, self.B)
            k.k_forces[bl, k.THREADS](self.x, self.v, self.mass, self.rho, self.c_sound, self.hs, self.B, self.R, rows,
                                      jlist, w, fw, s.av_alpha, s.av_beta, as_n, m.w_dp, self.acc, self.pav, self.pas,
                                      self.L, recon)
        return float(k.device_sum(self.pav)), float(k.device_sum(self.pas))

    def contact(self, st: State, dt: float, v_reg: float) -> tuple[float, int, float, float, np.ndarray]:
        k, lo = self.k, self.m.loading
        iv, lat = st.indenter_velocity_mm_s, st.indenter_lateral_mm
        k.k_contact[self._bl(), k.THREADS](self.x, self.v, self.acc, self.mass, dt, float(iv[0]), float(iv[1]),
                                           float(iv[2]), float(lat[0]), float(lat[1]), float(lat[2]),
                                           st.indenter_offset_mm, st.indenter_angle_rad, st.indenter_omega_rad_s,
                                           self.params, lo.contact_radius_mm, lo.contact_stiffness_n_per_mm,
                                           lo.friction_coefficient, v_reg, self.f_contact, self.fdiss, self.flag,
                                           self.torque)
        total = self.f_contact.copy_to_host().sum(axis=0)
        return (float(total @ np.asarray(lo.indenter.axis)), int(self.flag.copy_to_host().sum()),
                float(k.device_sum(self.fdiss)), float(k.device_sum(self.torque)), total)

    def finish(self, st: State, contact: bool) -> None:
        # f_contact stays zero without an indenter: one fused kernel either way
        self.k.k_add_contact_damping[self._bl(), self.k.THREADS](self.acc, self.f_contact, self.mass, self.v,
                                                                 self.m.settings.damping_per_s)

    def catch_ejecta(self, st: State, lo: np.ndarray, hi: np.ndarray) -> tuple[int, float]:
        """Stop particles outside [lo, hi] on the device (the CPU's catch_body)."""
        cuda, k = self.cuda, self.k
        k.k_catch[self._bl(), k.THREADS](self.x, self.v, self.acc, self.mass, cuda.to_device(lo), cuda.to_device(hi),
                                         self.ke_held, self.held)
        return int(round(float(k.device_sum(self.held)))), float(k.device_sum(self.ke_held))

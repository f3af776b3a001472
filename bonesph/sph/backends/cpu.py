"""The CPU backend: the step's stages as the compiled ``prange`` loops of
:mod:`bonesph.sph.backends.cpu_loops`, on the state's own NumPy arrays (the host owns
the state: a caller may edit it between steps), with the neighbour lists and work arrays
in the stepper's :class:`~bonesph.sph.step.Workspace`. The stage interface is listed in
:mod:`bonesph.sph.backends`.
"""

from __future__ import annotations

import numpy as np

from bonesph.sph.backends import member_mask
from bonesph.sph.model import Model, State, nonlocal_radius

__all__ = ["CpuBackend"]


class CpuBackend:
    """Launchers and memory of the CPU (see :mod:`bonesph.sph.backends`)."""

    device = "cpu"

    def __init__(self, model: Model, workspace) -> None:
        from bonesph.sph.backends import cpu_loops

        self.m = model
        self.ws = workspace
        self.k = cpu_loops
        self.second_order = model.settings.second_order
        #: per material block with a nonlocal radius: 1 on its particles (its average's neighbours)
        self.members = {k: member_mask(model.n, b.idx) for k, b in enumerate(model.materials)
                        if nonlocal_radius(b) > 0}

    # ------------------------------------------------------------------ memory
    def upload(self, st: State) -> None:
        """Nothing to move: the loops work on the state's arrays."""

    def download(self, st: State) -> None:
        """Nothing to move: the state's arrays are current."""

    def _buf(self, name: str, shape: tuple, dtype) -> np.ndarray:
        return self.ws.buffer(name, shape, dtype)

    # ------------------------------------------------------------------ stages
    def max_sq_speed(self, st: State) -> float:
        return float(self.k.max_sq_speed(st.v)) if self.m.n else 0.0

    def kick(self, st: State, dt: float) -> np.ndarray:
        m = self.m
        c = m.constraints
        n = m.n
        e_parts = self._buf("e_parts", (6, n), np.float64)
        self.f_pres = self._buf("f_pres", (n, 3), np.float64)
        iv = st.indenter_velocity_mm_s
        self.k.kick(st.v, st.acc, dt, m.mass, c.fixed, c.roller, c.prescribed, c.prescribed_velocity, st.f_contact,
                    iv[0], iv[1], iv[2], m.settings.damping_per_s, c.wall_mu, e_parts, self.f_pres)
        return e_parts.sum(axis=1)

    def prescribed_force(self) -> np.ndarray:
        return self.f_pres

    def drift(self, st: State, dt: float) -> None:
        m = self.m
        if m.settings.xsph_eps > 0:
            # the positions have not moved since the last force evaluation: its pairs hold
            nl = self.ws.pairs or self.neighbours(st)
            dv = np.empty_like(st.v)
            self.k.xsph_correction(st.v, m.mass, st.rho, nl.rows, nl.j, nl.w, m.settings.xsph_eps, dv)
            st.x += dt * (st.v + dv)
        else:
            self.k.drift(st.x, st.v, dt)

    def neighbours(self, st: State):
        """The pairs of the state's positions, from the workspace's Verlet lists."""
        return self.ws.neighbours(self.m, st.x)

    def correction(self, st: State, pairs) -> None:
        """The correction matrices alone (first order: correction_matrices; second: the
        rows A3 from gradient2 with zero velocities), for the rest state's forces."""
        m, s, n, dt_ = self.m, self.m.settings, self.m.n, st.x.dtype
        if self.second_order:
            C = self._buf("C2", (n, 3, 9), dt_)
            self.k.gradient2(st.x, np.zeros_like(st.v), m.mass, st.rho, pairs.rows, pairs.j, pairs.fw, m.h,
                             s.correction_det_min, s.correction_min_singular, s.correction_min_pivot, C,
                             np.empty(n, dt_), np.empty((n, 3, 3), dt_))
        else:
            C = self._buf("C", (n, 3, 3), dt_)
            if s.kernel_correction:
                self.k.correction_matrices(st.x, m.mass, st.rho, pairs.rows, pairs.j, pairs.fw, s.correction_det_min,
                                           s.correction_min_singular, C, np.empty(n, dt_))

    def gradient(self, st: State, pairs) -> None:
        m, s, n, dt_ = self.m, self.m.settings, self.m.n, st.x.dtype
        active = self._buf("active", (n,), dt_)
        L = self._buf("L", (n, 3, 3), dt_)
        if self.second_order:
            self.k.gradient2(st.x, st.v, m.mass, st.rho, pairs.rows, pairs.j, pairs.fw, m.h, s.correction_det_min,
                             s.correction_min_singular, s.correction_min_pivot, self._buf("C2", (n, 3, 9), dt_),
                             active, L)
        else:
            self.k.gradient(st.x, st.v, m.mass, st.rho, pairs.rows, pairs.j, pairs.fw, s.kernel_correction,
                            s.correction_det_min, s.correction_min_singular, self._buf("C", (n, 3, 3), dt_), active,
                            L)

    def split(self, st: State, dt: float) -> float:
        n, dt_ = self.m.n, st.x.dtype
        self.pw = self._buf("pw", (n,), np.float64)
        self.D = self._buf("D", (n, 3, 3), dt_)
        self.W = self._buf("W", (n, 3, 3), dt_)
        self.k.split_gradient(self._buf("L", (n, 3, 3), dt_), self.D, self.W, st.sig, self.m.mass, st.rho, dt,
                              self.pw)
        return float(self.pw.sum())

    def update_materials(self, st: State, dt: float) -> None:
        self.diss = self._buf("diss", (self.m.n,), st.x.dtype)
        self.diss[:] = 0.0
        for k, b in enumerate(self.m.materials):
            radius = nonlocal_radius(b)
            if radius > 0:  # the law softens by the nonlocal strain (softened_von_mises docstring)
                nl = self.ws.pairs or self.neighbours(st)
                kbar = self._buf("kbar", (self.m.n,), st.mat.dtype)
                k_local = self._buf("k_local", (self.m.n,), st.mat.dtype)
                self.k.nonlocal_average(b.idx, st.x, nl.rows, nl.j, self.members[k], self.m.volume0, st.mat,
                                        radius * radius, kbar)
                self.k.nonlocal_swap(b.idx, st.mat, kbar, k_local, 1)
            b.module.update_range(st.sig, self.D, self.W, dt, st.mat, b.packed, b.idx, self.diss,
                                    self.m.stress_scale, self.m.strain_scale)
            if radius > 0:
                self.k.nonlocal_swap(b.idx, st.mat, kbar, k_local, 0)

    def stress_power(self, st: State) -> tuple[float, float]:
        pd = self._buf("pd", (self.m.n,), np.float64)
        self.k.stress_power(st.sig, self.D, self.m.mass, st.rho, self.diss, self.pw, pd)
        return float(self.pw.sum()), float(pd.sum())

    def forces(self, st: State, pairs) -> tuple[float, float]:
        m, s, n, dt_ = self.m, self.m.settings, self.m.n, st.x.dtype
        R = self._buf("R", (n, 3, 3), dt_)  # the pair loops read R only when as_n > 0
        if s.artificial_stress_eps > 0:
            self.k.artificial_stress(st.sig, st.rho, s.artificial_stress_eps, R)  # every entry written
        pav = self._buf("pav", (n,), dt_)
        pas = self._buf("pas", (n,), dt_)
        c = m.wave_speeds(dt_)
        as_n = int(s.artificial_stress_n) if s.artificial_stress_eps > 0 else 0
        recon = 1.0 if s.av_reconstruct else 0.0  # L: this step's velocity gradients (gradients())
        if self.second_order:
            self.k.forces2(st.x, st.v, m.mass, st.rho, c, m.h, st.sig, R, pairs.rows, pairs.j, pairs.w, pairs.fw,
                           self._buf("C2", (n, 3, 9), dt_), s.av_alpha, s.av_beta, as_n, m.w_dp, st.acc, pav, pas,
                           self._buf("S2", (n, 3, 9), dt_), L=self._buf("L", (n, 3, 3), dt_), av_recon=recon,
                           hs=m.smoothing_lengths(dt_))
        else:
            self.k.forces(st.x, st.v, m.mass, st.rho, c, m.smoothing_lengths(dt_), st.sig, R, pairs.rows, pairs.j,
                          pairs.w, pairs.fw,
                          self._buf("C", (n, 3, 3), dt_), s.kernel_correction, s.av_alpha, s.av_beta, as_n, m.w_dp,
                          st.acc, pav, pas, self._buf("B", (n, 3, 3), dt_), self._buf("A", (n, 5), np.float64),
                          pairs.band, L=self._buf("L", (n, 3, 3), dt_), av_recon=recon)
        return float(pav.sum(dtype=np.float64)), float(pas.sum(dtype=np.float64))

    def contact(self, st: State, dt: float, v_reg: float) -> tuple[float, int, float, float, np.ndarray]:
        """Contact forces of the indenter into st.f_contact: the compiled loop for packed
        (revolved and meshed) indenters (the same contact_body as the GPU), the vectorised
        NumPy law for any other SDF. Returns the force along the indenter's axis [N], the
        particles in contact, the friction dissipation rate [mJ/s], the torque about the
        axis [N mm] and the sum of the particles' contact forces [N] (3,)."""
        from bonesph.sph.contact import contact_forces

        m = self.m
        lo = m.loading
        if m.indenter_params is not None:
            n = m.n
            f = np.empty((n, 3))  # becomes st.f_contact: not a reused buffer
            diss = self._buf("contact_diss", (n,), np.float64)
            flag = self._buf("contact_flag", (n,), np.int64)
            torque = self._buf("contact_torque", (n,), np.float64)
            iv, lat = st.indenter_velocity_mm_s, st.indenter_lateral_mm
            self.k.contact(st.x, st.v, st.acc, m.mass, dt, iv[0], iv[1], iv[2], lat[0], lat[1], lat[2],
                           st.indenter_offset_mm, st.indenter_angle_rad, st.indenter_omega_rad_s, m.indenter_params, lo.contact_radius_mm,
                           lo.contact_stiffness_n_per_mm, lo.friction_coefficient, v_reg, f, diss, flag, torque)
            st.f_contact = f
            total = f.sum(axis=0, dtype=np.float64)
            return (float(total @ np.asarray(lo.indenter.axis)), int(flag.sum()), float(diss.sum(dtype=np.float64)),
                    float(torque.sum(dtype=np.float64)), total)
        # the indenter moved across its axis by lateral: the particles moved back by it instead
        lat = np.asarray(st.indenter_lateral_mm, dtype=np.float64)
        res = contact_forces(st.x - lat if lat.any() else st.x, st.v, lo.indenter, st.indenter_offset_mm,
                             np.asarray(st.indenter_velocity_mm_s, dtype=np.float64),
                             contact_radius_mm=lo.contact_radius_mm, stiffness_n_per_mm=lo.contact_stiffness_n_per_mm,
                             friction_coefficient=lo.friction_coefficient, v_reg=v_reg, masses=m.mass,
                             dt=dt if dt > 0 else None, accelerations=st.acc, angle_rad=st.indenter_angle_rad,
                             omega_rad_s=st.indenter_omega_rad_s)
        st.f_contact = res.forces
        return res.axial_force_n, res.n_contact, res.friction_dissipation, res.torque_nmm, -res.indenter_force

    def finish(self, st: State, contact: bool) -> None:
        damping = self.m.settings.damping_per_s
        if contact or damping > 0:  # f_contact is zero without an indenter
            self.k.finish(st.acc, st.f_contact, self.m.mass, st.v, damping)

    def catch_ejecta(self, st: State, lo: np.ndarray, hi: np.ndarray) -> tuple[int, float]:
        n = st.x.shape[0]
        ke_i, held_i = np.empty(n), np.empty(n)
        self.k.catch_ejecta(st.x, st.v, st.acc, self.m.mass, lo, hi, ke_i, held_i)
        return int(held_i.sum()), float(ke_i.sum())

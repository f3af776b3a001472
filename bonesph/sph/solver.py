"""Explicit updated-Lagrangian SPH for solids: one leapfrog step, the stable time step,
the checks that stop a bad run, and the energy ledger.

Step n -> n+1 (state holds x^n, v^(n-1/2), sigma^n, rho^n, a^n):

1. kick:    v^(n+1/2) = v^(n-1/2) + dt a^n; fixed particles v = 0, prescribed v = v_p
2. drift:   x^(n+1) = x^n + dt (v^(n+1/2) [+ XSPH]); indenter moves by dt v_ind
3. neighbours of x^(n+1) (cell list), kernel values and gradients once per pair
4. L^(n+1/2) = 1/rho_i sum_j m_j (v_j - v_i) (x) C_i grad_i W_ij; D = sym L, W = skew L
5. rho^(n+1) = rho^n exp(-tr D dt) (continuity)
6. sigma^(n+1): each material's stress update (hypoelastic, Jaumann rate)
7. a^(n+1): stress divergence + viscosity + artificial stress + contact + damping

Energy: every force's work is booked with the same half-step velocities that move the
particles, so external work = kinetic + internal + dissipated + stabilisation to the
time-discretisation error (checked by the verification suite).
"""

from __future__ import annotations

import math

import numpy as np

from bonesph.sph.model import ENERGY_TERMS, Model, State

__all__ = ["SolverError", "initial_state", "stable_time_step", "step", "energy_balance", "run_steps", "set_device",
           "get_device"]

_DEVICE = {"name": "cpu", "solvers": {}}


def set_device(name: str) -> None:
    """Run :func:`step` on 'cpu' (default) or 'cuda'. On 'cuda' each step runs on the GPU
    (bonesph.sph.gpu.GpuSolver, one per model and state) and the state is copied back
    after every step, so callers can keep reading it; long runs should drive a GpuSolver
    directly and download only at output intervals."""
    from bonesph.errors import InputError

    if name not in ("cpu", "cuda"):
        raise InputError(f"device {name!r} is unknown", "choose --device cpu or --device cuda")
    if name == "cuda":
        from bonesph.sph.backend import cuda_available

        if not cuda_available():
            raise InputError("no CUDA device is visible to Numba", "run with --device cpu, or on a machine "
                             "with an NVIDIA GPU and numba-cuda installed")
    _DEVICE["name"] = name
    _DEVICE["solvers"] = {}


def get_device() -> str:
    """The device :func:`step` runs on."""
    return _DEVICE["name"]


class SolverError(RuntimeError):
    """The run cannot go on: NaN, escaping particles, an unstable time step."""


def initial_state(model: Model) -> State:
    """Rest state: x = x0, v = 0, rho = rho0, sigma = 0, with accelerations computed."""
    dt_type = np.float64 if model.settings.dtype == "float64" else np.float32
    n = model.n
    st = State(x=model.x0.astype(dt_type).copy(), v=np.zeros((n, 3), dt_type), rho=model.rho0.astype(dt_type).copy(),
               sig=np.zeros((n, 3, 3), dt_type), mat=np.zeros((n, model.n_state), dt_type),
               acc=np.zeros((n, 3), dt_type), f_contact=np.zeros((n, 3)))
    nl = st.cache["pairs"] = _neighbours(model, st)
    _Work(model).forces(st, nl, 0.0)
    return st


def _derived(model: Model, key, make):
    """A value derived from the frozen model, made on first use and kept on it (the model
    never changes, so it never goes stale; a model made with dataclasses.replace starts
    without it)."""
    store = model.__dict__.get("_derived")
    if store is None:
        store = {}
        object.__setattr__(model, "_derived", store)
    v = store.get(key)
    if v is None:
        v = store[key] = make()
    return v


def stable_time_step(model: Model, state: State) -> float:
    """dt = cfl h / (c_max + |v|_max), also below the contact spring's limit [s].

    The penalty spring k on the lightest particle m has period 2 pi sqrt(m/k); the
    step is kept below 0.3 sqrt(m/k) (a tenth of a period at cfl = 0.3).
    """
    from bonesph.sph import _cpu

    vmax = math.sqrt(_cpu.max_sq_speed(state.v)) if model.n else 0.0
    return stable_step_for(model, vmax)


def stable_step_for(model: Model, vmax: float) -> float:
    """The stable step of :func:`stable_time_step` for a largest particle speed vmax
    [mm/s] (shared by the CPU and GPU paths)."""
    s = model.settings
    c_max, m_min = _derived(model, "extremes", lambda: (float(model.c_sound.max()), float(model.mass.min())))
    dt = s.cfl * model.h / (c_max + vmax)
    k = model.loading.contact_stiffness_n_per_mm
    if model.loading.indenter is not None and k > 0:
        dt = min(dt, s.cfl * math.sqrt(m_min / k))
    return dt


def book_kick(model: Model, state: State, parts, dt: float, prescribed_force) -> None:
    """Book the kick's energy parts (sums of kick_body's e_parts rows) in the ledger and
    the force holding the prescribed velocities (shared by the CPU and GPU paths).

    Args:
        parts: the five sums (contact work rate, damping dissipation rate, kinetic
            energy, indenter work rate, prescribed work rate).
        prescribed_force: callable returning the (n, 3) per-particle holding forces
            (only called when there are prescribed particles).
    """
    lo = model.loading
    e = state.energy
    if lo.indenter is not None:
        e["contact_work"] += float(parts[0]) * dt
        # the indenter's work on the particles: (sum of contact forces) . v_indenter
        e["external_work"] += float(parts[3]) * dt
    e["damping_dissipation"] += float(parts[1]) * dt
    e["kinetic"] = float(parts[2])
    if lo.prescribed.size:
        e["external_work"] += float(parts[4]) * dt
        state.prescribed_force_n = prescribed_force()[lo.prescribed].sum(axis=0)


def step(model: Model, state: State, dt: float | None = None) -> State:
    """Advance ``state`` by one step (in place) and return it.

    Args:
        model: the frozen model.
        state: advanced in place.
        dt: the step [s]; None = the stable step. A step above the stable limit stops.

    Raises:
        SolverError: unstable step, NaN, particles leaving the domain.
    """
    if _DEVICE["name"] == "cuda":
        return _step_cuda(model, state, dt)
    dt_stable = stable_time_step(model, state)
    if dt is None:
        dt = dt_stable
    elif dt > dt_stable * (1 + 1e-9):
        raise SolverError(f"time step {dt:.3e} s is above the stable limit {dt_stable:.3e} s "
                          "(CFL on the wave speed and the contact spring); lower it or leave it automatic")
    w = _Work(model)
    w.kick_drift(state, dt)
    nl = state.cache["pairs"] = _neighbours(model, state)
    w.update_stress(state, nl, dt)
    w.forces(state, nl, dt)
    state.t += dt
    state.step += 1
    state.dt = dt
    return state


def _step_cuda(model: Model, state: State, dt: float | None) -> State:
    from bonesph.sph.gpu import GpuSolver

    key = (id(model), id(state))
    gs = _DEVICE["solvers"].get(key)
    if gs is None:
        _DEVICE["solvers"] = {key: GpuSolver(model, state)}  # one live solver at a time
        gs = _DEVICE["solvers"][key]
    gs.step(dt)
    gs.download(state)
    return state


def run_steps(model: Model, state: State, n_steps: int, *, check_every: int = 50, callback=None) -> State:
    """Advance n_steps stable steps, checking for NaN and escape every ``check_every``."""
    for k in range(n_steps):
        step(model, state)
        if (k + 1) % check_every == 0 or k == n_steps - 1:
            check_state(model, state)
        if callback is not None:
            callback(state)
    return state


def check_state(model: Model, state: State) -> None:
    """Stop on NaN or on particles outside the domain box.

    Raises:
        SolverError: naming the first bad particle.
    """
    bad = ~np.isfinite(state.x).all(axis=1) | ~np.isfinite(state.v).all(axis=1) \
        | ~np.isfinite(state.sig.reshape(model.n, 9)).all(axis=1)
    if bad.any():
        i = int(np.flatnonzero(bad)[0])
        raise SolverError(f"NaN in particle {i} at step {state.step} (t = {state.t:.4e} s): "
                          f"{int(bad.sum())} particles affected; lower the CFL number or check the loading")
    out = (state.x < model.domain_lo).any(axis=1) | (state.x > model.domain_hi).any(axis=1)
    if out.any():
        i = int(np.flatnonzero(out)[0])
        raise SolverError(f"particle {i} left the domain at step {state.step}: x = {state.x[i].tolist()} mm "
                          f"(domain {model.domain_lo.tolist()} .. {model.domain_hi.tolist()})")


def energy_balance(state: State) -> dict:
    """The ledger with the balance error.

    error = external_work - (kinetic + internal + viscous + damping + friction
            + penalty) + artificial_stress_work, with penalty = contact_work
            reconciliation: the contact work on the particles minus the indenter's work
            is the energy stored in the penalty springs plus friction.

    Returns:
        dict of ENERGY_TERMS plus 'penalty_energy', 'balance_error' and
        'balance_error_rel' (relative to the external work) [mJ].
    """
    e = dict(state.energy)
    penalty = e["external_work"] - e["contact_work"] - e["friction_dissipation"]
    stored = (e["kinetic"] + e["internal"] + e["viscous_dissipation"] + e["damping_dissipation"]
              + e["friction_dissipation"] + penalty - e["artificial_stress_work"])
    err = e["external_work"] - stored
    e["penalty_energy"] = penalty
    e["elastic_energy"] = e["internal"] - e["plastic_dissipation"]
    e["balance_error"] = err
    ref = max(abs(e["external_work"]), abs(e["kinetic"]) + abs(e["internal"]), 1e-300)
    e["balance_error_rel"] = err / ref
    return e


def constraint_arrays(model: Model):
    """Per-particle constraint arrays of the loading (built once per model, shared by the
    CPU and GPU kicks): fixed flag (n,) int8, roller mask (n, 3) int8, prescribed flag
    (n,) int8, prescribed velocity (n, 3) [mm/s]."""
    def make():
        lo = model.loading
        n = model.n
        fixed = np.zeros(n, np.int8)
        fixed[lo.fixed] = 1
        roller = np.zeros((n, 3), np.int8)
        if lo.roller.size:
            roller[lo.roller] = np.broadcast_to(lo.roller_axes, (lo.roller.size, 3))
        pres = np.zeros(n, np.int8)
        pres_v = np.zeros((n, 3))
        if lo.prescribed.size:
            pres[lo.prescribed] = 1
            pres_v[lo.prescribed] = lo.prescribed_velocity
        return fixed, roller, pres, pres_v

    return _derived(model, "constraints", make)


def sound_speeds(model: Model, dtype) -> np.ndarray:
    """The model's wave speeds in the state's dtype (converted once per model and dtype)."""
    return _derived(model, ("c_sound", np.dtype(dtype)), lambda: np.ascontiguousarray(model.c_sound, dtype=dtype))


def _neighbours(model: Model, state: State):
    """The pairs of the state's positions, from its Verlet lists (made on first use)."""
    from bonesph.sph.kernels import KERNEL_IDS
    from bonesph.sph.neighbours import VerletLists

    s = model.settings
    vl = state.cache.get("verlet")
    if vl is None or vl.h != model.h:
        # W_ij only where a term reads it (artificial stress, XSPH)
        vl = state.cache["verlet"] = VerletLists(model.h, KERNEL_IDS[s.kernel], kernel_values=s.xsph_eps > 0
                                                 or s.artificial_stress_eps > 0)
    return vl.update(state.x)


def _second_order(s) -> bool:
    """The second-order kernel correction is on (settings.correction_order)."""
    return bool(s.kernel_correction) and int(s.correction_order) == 2


def _buffer(st: State, name: str, shape: tuple, dtype) -> np.ndarray:
    """A work array kept in the state's cache and reused step to step (its contents are
    whatever the last step left). Fresh arrays of this size cost page faults every step:
    ~4,700 a step at 100,000 particles, measured."""
    bufs = st.cache.setdefault("buffers", {})
    b = bufs.get(name)
    if b is None or b.shape != shape or b.dtype != np.dtype(dtype):
        b = bufs[name] = np.empty(shape, dtype)
    return b


class _Work:
    """The pieces of one step (a namespace over the compiled loops)."""

    def __init__(self, model: Model) -> None:
        from bonesph.sph import _cpu

        self.m = model
        self.k = _cpu

    def kick_drift(self, st: State, dt: float) -> None:
        """Kick (with constraints and the energy of the forces of a^n), then drift."""
        m = self.m
        lo = m.loading
        fixed, roller, pres, pres_v = constraint_arrays(m)
        n = m.n
        e_parts = _buffer(st, "e_parts", (5, n), np.float64)
        f_pres = _buffer(st, "f_pres", (n, 3), np.float64)
        self.k.kick(st.v, st.acc, dt, m.mass, fixed, roller, pres, pres_v, st.f_contact, st.indenter_speed,
                    m.settings.damping_per_s, e_parts, f_pres)
        book_kick(m, st, e_parts.sum(axis=1), dt, lambda: f_pres)
        if m.settings.xsph_eps > 0:
            # the positions have not moved since the last force evaluation: its pairs hold
            nl = st.cache.get("pairs") or _neighbours(m, st)
            dv = np.empty_like(st.v)
            self.k.xsph_correction(st.v, m.mass, st.rho, nl.rows, nl.j, nl.w, m.settings.xsph_eps, dv)
            st.x += dt * (st.v + dv)
        else:
            self.k.drift(st.x, st.v, dt)
        if lo.indenter is not None:
            st.indenter_speed = lo.indenter_velocity(st.t + 0.5 * dt, st.indenter_offset_mm)
            st.indenter_offset_mm += dt * st.indenter_speed

    def update_stress(self, st: State, nl, dt: float) -> None:
        m = self.m
        s = m.settings
        n = m.n
        dt_ = st.x.dtype
        active = _buffer(st, "active", (n,), dt_)
        L = _buffer(st, "L", (n, 3, 3), dt_)
        if _second_order(s):
            C = _buffer(st, "C2", (n, 3, 9), dt_)
            self.k.gradient2(st.x, st.v, m.mass, st.rho, nl.rows, nl.j, nl.fw, m.h, s.correction_det_min,
                             s.correction_min_singular, s.correction_min_pivot, C, active, L)
        else:
            C = _buffer(st, "C", (n, 3, 3), dt_)
            self.k.gradient(st.x, st.v, m.mass, st.rho, nl.rows, nl.j, nl.fw, s.kernel_correction,
                            s.correction_det_min, s.correction_min_singular, C, active, L)
        self._C = C
        D = _buffer(st, "D", (n, 3, 3), dt_)
        Wsp = _buffer(st, "W", (n, 3, 3), dt_)
        pw = _buffer(st, "pw", (n,), np.float64)
        self.k.split_gradient(L, D, Wsp, st.sig, m.mass, st.rho, dt, pw)
        p0 = float(pw.sum())
        diss = _buffer(st, "diss", (n,), dt_)
        diss[:] = 0.0
        for b in m.materials:
            b.module.update_range(st.sig, D, Wsp, dt, st.mat, b.packed, b.idx, diss)
        pd = _buffer(st, "pd", (n,), np.float64)
        self.k.stress_power(st.sig, D, m.mass, st.rho, diss, pw, pd)
        st.energy["internal"] += 0.5 * (p0 + float(pw.sum())) * dt
        st.energy["plastic_dissipation"] += float(pd.sum())

    def forces(self, st: State, nl, dt: float) -> None:
        """a^(n+1) at x^(n+1); the stabilisation and friction powers are booked over dt."""
        m = self.m
        s = m.settings
        n = m.n
        C = getattr(self, "_C", None)
        if C is None and _second_order(s):
            C = np.empty((n, 3, 9), st.x.dtype)
            self.k.gradient2(st.x, np.zeros_like(st.v), m.mass, st.rho, nl.rows, nl.j, nl.fw, m.h,
                             s.correction_det_min, s.correction_min_singular, s.correction_min_pivot, C,
                             np.empty(n, st.x.dtype), np.empty((n, 3, 3), st.x.dtype))
        if C is None:
            C = np.empty((n, 3, 3), st.x.dtype)
            if s.kernel_correction:
                active = np.empty(n, st.x.dtype)
                self.k.correction_matrices(st.x, m.mass, st.rho, nl.rows, nl.j, nl.fw, s.correction_det_min,
                                           s.correction_min_singular, C,
                                           active)
        dt_ = st.x.dtype
        R = _buffer(st, "R", (n, 3, 3), dt_)  # the pair loops read R only when as_n > 0
        if s.artificial_stress_eps > 0:
            self.k.artificial_stress(st.sig, st.rho, s.artificial_stress_eps, R)  # every entry written
        pav = _buffer(st, "pav", (n,), dt_)
        pas = _buffer(st, "pas", (n,), dt_)
        c = sound_speeds(m, dt_)
        as_n = int(s.artificial_stress_n) if s.artificial_stress_eps > 0 else 0
        if _second_order(s):
            self.k.forces2(st.x, st.v, m.mass, st.rho, c, m.h, st.sig, R, nl.rows, nl.j, nl.w, nl.fw, C,
                           s.av_alpha, s.av_beta, as_n, m.w_dp, st.acc, pav, pas,
                           _buffer(st, "S2", (n, 3, 9), dt_))
        else:
            self.k.forces(st.x, st.v, m.mass, st.rho, c, m.h, st.sig, R, nl.rows, nl.j, nl.w, nl.fw, C,
                          s.kernel_correction, s.av_alpha, s.av_beta, as_n, m.w_dp, st.acc, pav, pas,
                          _buffer(st, "B", (n, 3, 3), dt_), _buffer(st, "A", (n, 5), np.float64), nl.band)
        st.energy["viscous_dissipation"] += float(pav.sum(dtype=np.float64)) * dt
        st.energy["artificial_stress_work"] += float(pas.sum(dtype=np.float64)) * dt
        lo = m.loading
        if lo.indenter is not None:
            self._contact(st, dt)
        if s.damping_per_s > 0:
            st.acc -= s.damping_per_s * st.v

    def _contact(self, st: State, dt: float) -> None:
        """Contact forces of the indenter; compiled loop for revolved indenters (the same
        contact_body as the GPU), the vectorised NumPy law for any other SDF."""
        from bonesph.sph.contact import DEFAULT_V_REG_FRACTION, contact_forces

        m = self.m
        lo = m.loading
        v_reg = DEFAULT_V_REG_FRACTION * abs(st.indenter_speed)
        if hasattr(lo.indenter, "pack"):
            n = m.n
            f = np.empty((n, 3))  # becomes st.f_contact: not a reused buffer
            diss = _buffer(st, "contact_diss", (n,), np.float64)
            flag = _buffer(st, "contact_flag", (n,), np.int64)
            self.k.contact(st.x, st.v, st.acc, m.mass, dt, st.indenter_speed, st.indenter_offset_mm,
                           self._packed_indenter(), lo.contact_radius_mm, lo.contact_stiffness_n_per_mm,
                           lo.friction_coefficient, v_reg, f, diss, flag)
            total = f.sum(axis=0, dtype=np.float64)
            st.f_contact = f
            st.indenter_force_n = float(total @ np.asarray(lo.indenter.axis))
            st.n_contact = int(flag.sum())
            st.energy["friction_dissipation"] += float(diss.sum(dtype=np.float64)) * dt
        else:
            res = contact_forces(st.x, st.v, lo.indenter, st.indenter_offset_mm,
                                 np.array([0.0, 0.0, st.indenter_speed]),
                                 contact_radius_mm=lo.contact_radius_mm,
                                 stiffness_n_per_mm=lo.contact_stiffness_n_per_mm,
                                 friction_coefficient=lo.friction_coefficient, v_reg=v_reg, masses=m.mass,
                                 dt=dt if dt > 0 else None, accelerations=st.acc)
            st.f_contact = res.forces
            st.indenter_force_n = res.axial_force_n
            st.n_contact = res.n_contact
            st.energy["friction_dissipation"] += res.friction_dissipation * dt
        st.acc += (st.f_contact / m.mass[:, None]).astype(st.acc.dtype)

    def _packed_indenter(self) -> np.ndarray:
        return _derived(self.m, "indenter",
                        lambda: np.ascontiguousarray(self.m.loading.indenter.pack(), dtype=np.float64))

"""The solver step, written once for every device, and the stepper that drives it.

Explicit updated-Lagrangian SPH for solids. Step n -> n+1 (the state holds x^n,
v^(n-1/2), sigma^n, rho^n, a^n), each stage a call to the backend
(:mod:`bonesph.sph.backends`), the energy bookkeeping here:

1. kick:    v^(n+1/2) = v^(n-1/2) + dt a^n; fixed particles v = 0, prescribed v = v_p
2. drift:   x^(n+1) = x^n + dt (v^(n+1/2) [+ XSPH]); the indenter moves by dt v_ind
3. neighbours of x^(n+1), the kernel gradient factor once per pair
4. L^(n+1/2) = 1/rho_i sum_j m_j (v_j - v_i) (x) C_i grad_i W_ij; D = sym L, W = skew L
5. rho^(n+1) = rho^n exp(-tr D dt) (continuity)
6. sigma^(n+1): each material's stress update (hypoelastic, Jaumann rate)
7. a^(n+1): stress divergence + viscosity + artificial stress + contact + damping

Energy: every force's work is booked with the same half-step velocities that move the
particles, so external work = kinetic + internal + dissipated + stabilisation to the
time-discretisation error (checked by the verification suite).

Who owns the state: on the CPU the stepper advances the state's own arrays, and a caller
may read or edit them between steps (the neighbour lists follow moved particles). On a
GPU the device holds the arrays between steps: :meth:`Stepper.state` is current in its
scalars (time, step, indenter, energies) after every step, and in its arrays after
:meth:`Stepper.download`, which hands them back read-only (an edit raises);
:meth:`Stepper.edit` hands them back writable and the next step uploads them first.

    stepper = make_stepper(model)              # the rest state, accelerations computed
    stepper = make_stepper(model, state, "cuda")
    for _ in range(n):
        stepper.step()
    st = stepper.download()
"""

from __future__ import annotations

import math

import numpy as np

from bonesph.errors import InputError
from bonesph.sph.backends import DEVICES, cuda_available
from bonesph.sph.model import Model, State
from bonesph.sph.motion import move_indenter
from bonesph.sph.solver import SolverError, book_kick, check_state, stable_step_for

__all__ = ["Workspace", "Stepper", "make_stepper", "make_backend", "initial_state", "advance", "rest_state"]


def make_backend(device: str, model: Model, state: State, workspace: "Workspace"):
    """The backend of ``device`` for a model, holding ``state``'s arrays.

    Raises:
        InputError: an unknown device, or 'cuda' where no CUDA device is visible.
    """
    if device == "cpu":
        from bonesph.sph.backends.cpu import CpuBackend

        return CpuBackend(model, workspace)
    if device == "cuda":
        if not cuda_available():
            raise InputError("no CUDA device is visible to Numba", "run with --device cpu, or on a machine "
                             "with an NVIDIA GPU and numba-cuda installed")
        from bonesph.sph.backends.cuda import CudaBackend

        return CudaBackend(model, state)
    raise InputError(f"device {device!r} is unknown", f"choose one of {', '.join(DEVICES)} (--device cpu)")


class Workspace:
    """What a stepper keeps from step to step that is not state: the neighbour lists and
    the work arrays (reused: fresh arrays of this size cost page faults every step,
    ~4,700 a step at 100,000 particles, measured)."""

    def __init__(self) -> None:
        self.verlet = None
        self.pairs = None
        self._buffers: dict = {}

    def buffer(self, name: str, shape: tuple, dtype) -> np.ndarray:
        """A work array kept from step to step (its contents are whatever the last step
        left)."""
        b = self._buffers.get(name)
        if b is None or b.shape != shape or b.dtype != np.dtype(dtype):
            b = self._buffers[name] = np.empty(shape, dtype)
        return b

    def neighbours(self, model: Model, x: np.ndarray):
        """The pairs of positions x, from the Verlet lists (made on first use)."""
        from bonesph.sph.kernels import KERNEL_IDS
        from bonesph.sph.neighbours import VerletLists

        s = model.settings
        # new lists for another h or other particle sizes; a model made from this one by
        # dataclasses.replace shares its h_particle, and its lists carry over
        if self.verlet is None or self.verlet.h != model.h or self.verlet.h_particle is not model.h_particle:
            # W_ij only where a term reads it (artificial stress, XSPH)
            self.verlet = VerletLists(model.h, KERNEL_IDS[s.kernel],
                                      kernel_values=s.xsph_eps > 0 or s.artificial_stress_eps > 0,
                                      hs=model.h_particle)
        self.pairs = self.verlet.update(x)
        return self.pairs

    def reset_neighbours(self) -> None:
        """Drop the neighbour lists (rebuilt on the next step)."""
        self.verlet = None
        self.pairs = None


def rest_state(model: Model) -> State:
    """x = x0, v = 0, rho = rho0, sigma = 0, no accelerations yet; the material state zero
    except what a material's ``initial_state`` writes."""
    dt_type = np.float64 if model.settings.dtype == "float64" else np.float32
    n = model.n
    mat = np.zeros((n, model.n_state), dt_type)
    for b in model.materials:  # a material whose state starts from the particles (crushable_bone)
        init = getattr(b.module, "initial_state", None)
        if init is not None:
            init(mat, b.idx, model.bone_fraction)
    return State(x=model.x0.astype(dt_type).copy(), v=np.zeros((n, 3), dt_type), rho=model.rho0.astype(dt_type).copy(),
                 sig=np.zeros((n, 3, 3), dt_type), mat=mat, acc=np.zeros((n, 3), dt_type), f_contact=np.zeros((n, 3)))


def _v_reg(model: Model, st: State) -> float:
    """The friction's regularisation speed: DEFAULT_V_REG_FRACTION of the fastest surface
    speed of the indenter (its translation, or its rim's speed omega r_max when it turns)."""
    from bonesph.sph.contact import DEFAULT_V_REG_FRACTION

    rim = abs(st.indenter_omega_rad_s) * model.indenter_rim_mm
    v = st.indenter_velocity_mm_s
    return DEFAULT_V_REG_FRACTION * max(math.sqrt(float(v @ v)), rim)


def _accelerations(model: Model, st: State, be, pairs, dt: float) -> None:
    """Stage 7: a^(n+1) at x^(n+1); the stabilisation and friction powers booked over dt."""
    pav, pas = be.forces(st, pairs)
    st.energy["viscous_dissipation"] += pav * dt
    st.energy["artificial_stress_work"] += pas * dt
    lo = model.loading
    touching = lo.indenter is not None
    if touching:
        force, n_contact, friction, torque, total = be.contact(st, dt, _v_reg(model, st))
        st.indenter_force_n = force
        st.indenter_torque_nmm = torque
        st.indenter_force_vector_n = -np.asarray(total, dtype=np.float64)
        st.n_contact = n_contact
        st.energy["friction_dissipation"] += friction * dt
    be.finish(st, touching)


def advance(model: Model, st: State, be, dt: float) -> None:
    """One leapfrog step of ``st`` by ``dt`` [s] on backend ``be`` (the stages of the
    module docstring)."""
    lo = model.loading
    e = st.energy
    # 1-2: kick (energy of the forces of a^n with the step's mean velocity), drift
    book_kick(model, st, be.kick(st, dt), dt, be.prescribed_force)
    be.drift(st, dt)
    if lo.indenter is not None:
        move_indenter(model.motion, st, dt, axis=model.indenter_axis, v_ref=lo.indenter_speed_mm_s,
                      rim_mm=model.indenter_rim_mm)
    # 3-6: neighbours, velocity gradient, density, stress
    pairs = be.neighbours(st)
    be.gradient(st, pairs)
    p0 = be.split(st, dt)  # the stress power with rho^n in the volume
    be.update_materials(st, dt)
    p1, pd = be.stress_power(st)
    e["internal"] += 0.5 * (p0 + p1) * dt
    e["plastic_dissipation"] += pd
    # 7: accelerations
    _accelerations(model, st, be, pairs, dt)
    st.t += dt
    st.step += 1
    st.dt = dt


class Stepper:
    """Advances one state of one model on one device (made by :func:`make_stepper`).

    Attributes:
        model: the frozen model.
        device: 'cpu' or 'cuda'.
        workspace: the neighbour lists and work arrays (CPU).
    """

    #: particles further than this many spacings beyond the specimen's initial box are
    #: stopped as ejecta (the solver's domain, which stops the run, is 20 spacings out)
    CATCH_SPACINGS = 10

    def __init__(self, model: Model, state: State, device: str = "cpu", workspace: Workspace | None = None) -> None:
        self.model = model
        self.device = device
        self.workspace = workspace or Workspace()
        self._state = state
        self._check_shape(state)
        self.backend = make_backend(device, model, state, self.workspace)
        self._host_edits = False  # the host's arrays are to be uploaded before the next step

    def _check_shape(self, st: State) -> None:
        if st.x.shape != (self.model.n, 3):
            raise SolverError(f"the state has {st.x.shape[0]} particles, the model {self.model.n}; "
                              "make a new stepper for another model")

    @property
    def state(self) -> State:
        """The state (its arrays current on the CPU; on a GPU after :meth:`download`)."""
        return self._state

    def download(self) -> State:
        """The state with its arrays current (on a GPU: copied back, read-only)."""
        if self.device != "cpu":
            self.backend.download(self._state)
        return self._state

    def edit(self) -> State:
        """The state, current and writable; on a GPU the next step uploads it first."""
        st = self.download()
        if self.device != "cpu":
            for a in (st.x, st.v, st.rho, st.sig, st.mat, st.acc):
                a.flags.writeable = True
            self._host_edits = True
        return st

    def stable_dt(self) -> float:
        """dt = cfl h / (c_max + |v|_max), below the contact spring's limit [s]."""
        import math

        return stable_step_for(self.model, math.sqrt(self.backend.max_sq_speed(self._state)))

    def step(self, dt: float | None = None) -> State:
        """Advance one step (dt None: the stable step; above it stops) and return the state.

        Raises:
            SolverError: a step above the stable limit.
        """
        st = self._state
        if self._host_edits:
            self._check_shape(st)
            self.backend.upload(st)
            self._host_edits = False
        dt_stable = self.stable_dt()
        if dt is None:
            dt = dt_stable
        elif dt > dt_stable * (1 + 1e-9):
            raise SolverError(f"time step {dt:.3e} s is above the stable limit {dt_stable:.3e} s "
                              "(CFL on the wave speed and the contact spring); lower it or leave it automatic")
        advance(self.model, st, self.backend, dt)
        return st

    def run(self, n_steps: int, *, check_every: int = 50, callback=None) -> State:
        """Advance n_steps stable steps, checking for NaN and escape every ``check_every``."""
        for k in range(n_steps):
            self.step()
            if (k + 1) % check_every == 0 or k == n_steps - 1:
                check_state(self.model, self.download())
            if callback is not None:
                callback(self._state)
        return self._state

    def catch_ejecta(self) -> int:
        """Stop particles thrown clear of the specimen (fragments squeezed out of the open
        face): their velocity is set to zero and the kinetic energy taken is booked as
        damping dissipation, so the ledger still closes. The same body (particle_loops.
        catch_body) on every device. Returns how many are held."""
        m, st = self.model, self._state
        margin = (20 - self.CATCH_SPACINGS) * m.spacing_mm
        lo = np.asarray(m.domain_lo + margin, dtype=np.float64)
        hi = np.asarray(m.domain_hi - margin, dtype=np.float64)
        held, ke = self.backend.catch_ejecta(st, lo, hi)
        st.energy["damping_dissipation"] += ke
        return held

    def check(self) -> int:
        """Catch ejecta, then stop on NaN or on particles leaving the domain (on a GPU the
        host copy is refreshed first). Returns how many particles are held."""
        held = self.catch_ejecta()
        check_state(self.model, self.download())
        return held

    def reset_neighbours(self) -> None:
        """Drop the neighbour lists (rebuilt on the next step): a resumed run rebuilds
        them at the same step, so both runs sum the same pairs in the same order."""
        self.workspace.reset_neighbours()

    @property
    def last_pairs(self) -> int:
        """Directed pairs of the last neighbour search."""
        return self.backend.last_pairs if self.device != "cpu" else self.workspace.pairs.pair_count


def make_stepper(model: Model, state: State | None = None, device: str = "cpu") -> Stepper:
    """A stepper for ``model`` on ``device``.

    Args:
        model: the frozen model.
        state: the state to advance (its accelerations current, as a stepper leaves
            them); None: the rest state, whose accelerations are computed here (on the
            CPU, the stepper's own lists then serve the first step).
        device: 'cpu' or 'cuda'.

    Raises:
        InputError: an unknown device, or 'cuda' without a CUDA device.
    """
    if state is not None:
        return Stepper(model, state, device)
    ws = Workspace()
    st = rest_state(model)
    cpu = Stepper(model, st, "cpu", ws)
    pairs = cpu.backend.neighbours(st)
    cpu.backend.correction(st, pairs)
    _accelerations(model, st, cpu.backend, pairs, 0.0)
    return cpu if device == "cpu" else Stepper(model, st, device)


def initial_state(model: Model) -> State:
    """The rest state with its accelerations computed (``make_stepper(model).state``;
    a stepper made later for it builds its own neighbour lists)."""
    return make_stepper(model).state

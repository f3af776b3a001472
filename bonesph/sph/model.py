"""The frozen solver model (what does not change during a run) and the mutable state.

:class:`Model` holds masses, the rest configuration, per-material index sets with their
packed parameters, boundary-condition sets, the indenter and the settings. :class:`State`
holds what a step advances: positions, half-step velocities, density, stress, material
internal variables, accelerations, time, indenter displacement and the energy ledger.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from types import ModuleType
from typing import Any

import numpy as np

from bonesph.errors import InputError
from bonesph.sph.settings import SolverSettings

__all__ = ["MaterialBlock", "Loading", "Constraints", "Model", "State", "ENERGY_TERMS", "build_model",
           "nonlocal_radius"]

#: Energy ledger entries [mJ], accumulated in float64 (see Solver.energy_balance).
ENERGY_TERMS = (
    "kinetic",              # 1/2 m v^2 at the latest half step
    "internal",             # int sigma : D dV dt (elastic + plastic)
    "plastic_dissipation",  # int sigma : D_p dV dt (from the material laws)
    "viscous_dissipation",  # artificial viscosity
    "artificial_stress_work",  # work done by the artificial-stress forces on the particles
    "damping_dissipation",  # mass-proportional damping
    "contact_work",         # work of the contact forces on the particles
    "friction_dissipation",  # tangential contact forces x slip
    "wall_friction_dissipation",  # Coulomb friction of particles on rollers (Loading.roller_friction)
    "external_work",        # work of the indenter (F . v_indenter) and of prescribed BCs
    "indenter_work",        # the indenter's share of external_work (the penalty springs' reconciliation)
)


@dataclass(frozen=True, eq=False)
class MaterialBlock:
    """One material and the particles made of it.

    Attributes:
        name: 'bone', 'resin', ...
        module: the material module (elastic, softened_von_mises, resin).
        params: its parameter dataclass.
        packed: the parameter vector of its compiled kernels.
        idx: indices of its particles, int64.
    """

    name: str
    module: ModuleType
    params: Any
    packed: np.ndarray
    idx: np.ndarray


def nonlocal_radius(block: MaterialBlock) -> float:
    """The radius R [mm] over which the block's softening reads the nonlocal plastic strain
    (``nonlocal_radius_mm`` of its parameters; 0: local, and for materials without it)."""
    return float(getattr(block.params, "nonlocal_radius_mm", 0.0) or 0.0)


@dataclass(frozen=True, kw_only=True)
class Loading:
    """Displacement control of the indenter and kinematic boundary conditions.

    Attributes:
        indenter: a :class:`bonesph.sph.indenters.Indenter` or None.
        indenter_speed_mm_s: speed along +z once the ramp is over [mm/s].
        angular_speed_rad_s: the indenter's angular speed about its axis once the ramp
            is over [rad/s] (the same ramp and stop as the speed).
        ramp_time_s: the speed rises smoothly (half sine) from 0 over this time [s].
        stop_offset_mm: the indenter stops (speed 0) once its displacement reaches this
            [mm]; None = never.
        friction_coefficient: Coulomb mu between indenter and particles.
        contact_stiffness_n_per_mm: penalty stiffness k_n [N/mm].
        contact_radius_mm: particles interact when phi < this (default half a spacing).
        fixed: indices of particles held fixed (v = 0), int64.
        prescribed: indices of particles with prescribed velocity, int64.
        prescribed_velocity: their velocity [mm/s], shape (len(prescribed), 3) or (3,).
        roller: indices of particles with some velocity components held at zero
            (rollers, symmetry planes, lateral confinement), int64.
        roller_axes: which components, bool shape (len(roller), 3) or (3,).
        roller_friction: Coulomb coefficient between the rollers and their walls, one
            value or shape (len(roller),); 0: frictionless (the kick, kick_body).
        segments: the indenter's motion in phases (:mod:`bonesph.sph.motion`); empty:
            the one segment of the speed, ramp and stop above (:meth:`motion`).
    """

    indenter: Any = None
    indenter_speed_mm_s: float = 0.0
    angular_speed_rad_s: float = 0.0
    ramp_time_s: float = 0.0
    stop_offset_mm: float | None = None
    friction_coefficient: float = 0.0
    contact_stiffness_n_per_mm: float = 0.0
    contact_radius_mm: float = 0.0
    fixed: np.ndarray = field(default_factory=lambda: np.empty(0, np.int64))
    prescribed: np.ndarray = field(default_factory=lambda: np.empty(0, np.int64))
    prescribed_velocity: np.ndarray = field(default_factory=lambda: np.zeros(3))
    roller: np.ndarray = field(default_factory=lambda: np.empty(0, np.int64))
    roller_axes: np.ndarray = field(default_factory=lambda: np.zeros(3, bool))
    roller_friction: Any = 0.0
    segments: tuple = ()

    def motion(self) -> tuple:
        """The indenter's motion segments (:class:`bonesph.sph.motion.Segment`)."""
        if self.segments:
            return self.segments
        from bonesph.sph.motion import Segment

        return (Segment.legacy(self.indenter_speed_mm_s, self.angular_speed_rad_s, self.ramp_time_s,
                               self.stop_offset_mm),)

    def indenter_velocity(self, t: float, offset_mm: float = 0.0) -> float:
        """Indenter speed at time t [mm/s] (half-sine ramp, then constant, 0 once stopped)."""
        return self.indenter_speed_mm_s * self._ramp(t, offset_mm)

    def indenter_angular_velocity(self, t: float, offset_mm: float = 0.0) -> float:
        """Angular speed about the indenter's axis at time t [rad/s] (the speed's ramp and stop)."""
        return self.angular_speed_rad_s * self._ramp(t, offset_mm)

    def _ramp(self, t: float, offset_mm: float) -> float:
        if self.stop_offset_mm is not None and offset_mm >= self.stop_offset_mm:
            return 0.0
        if self.ramp_time_s > 0 and t < self.ramp_time_s:
            return 0.5 * (1 - np.cos(np.pi * t / self.ramp_time_s))
        return 1.0


@dataclass(frozen=True, eq=False)
class Constraints:
    """The loading's kinematic constraints as per-particle arrays (what the kick reads).

    Attributes:
        fixed: 1 where v = 0, int8 (n,).
        roller: 1 where that velocity component is held at 0, int8 (n, 3).
        prescribed: 1 where the velocity is prescribed, int8 (n,).
        prescribed_velocity: that velocity [mm/s], (n, 3) (0 elsewhere).
        wall_mu: the wall friction coefficient of each roller particle, float64 (n,)
            (0 elsewhere).
    """

    fixed: np.ndarray
    roller: np.ndarray
    prescribed: np.ndarray
    prescribed_velocity: np.ndarray
    wall_mu: np.ndarray

    @classmethod
    def of(cls, lo: Loading, n: int) -> "Constraints":
        """The arrays of loading ``lo`` for n particles."""
        fixed = np.zeros(n, np.int8)
        fixed[lo.fixed] = 1
        roller = np.zeros((n, 3), np.int8)
        wall_mu = np.zeros(n)
        if lo.roller.size:
            roller[lo.roller] = np.broadcast_to(lo.roller_axes, (lo.roller.size, 3))
            mu = np.broadcast_to(np.asarray(lo.roller_friction, dtype=np.float64), (lo.roller.size,))
            if not np.all(np.isfinite(mu) & (mu >= 0)):
                raise InputError("the rollers' friction coefficient must be >= 0",
                                 "give roller_friction as one coefficient or one per roller particle")
            wall_mu[lo.roller] = mu
        pres = np.zeros(n, np.int8)
        pres_v = np.zeros((n, 3))
        if lo.prescribed.size:
            pres[lo.prescribed] = 1
            pres_v[lo.prescribed] = lo.prescribed_velocity
        return cls(fixed, roller, pres, pres_v, wall_mu)


@dataclass(frozen=True, eq=False, kw_only=True)
class Model:
    """Everything about a run that does not change while it runs.

    The fields after ``original_index`` are derived from the others when the model is
    made (also by ``dataclasses.replace``, so they never go stale): the constraint
    arrays, the extremes of the stable step, the packed indenter of the compiled contact
    loop (None for an indenter without a packed form), the wave speeds in float32.

    ``stress_scale`` (n,) is each particle's stress scale s_i (partial-volume particles:
    s_i = phi_i^k, :mod:`bonesph.specimen.particles`; ones otherwise): the particle is its
    material with every stress parameter times s_i (the material loops,
    :mod:`bonesph.sph.materials.loops`), and its wave speed is c sqrt(s_i) (its mass is
    kept: at s_i < 1 that is mass scaling, inertia only, as for the resin).
    ``strain_scale`` (n,) r_i (ones unless the partial-volume strength has its own
    exponent): the law sees r_i D, so the particle's curve is the material's stretched by
    s_i in stress and 1 / r_i in strain (modulus s_i r_i E, flow stresses s_i sigma_u);
    its wave speed is then c sqrt(s_i r_i).

    ``bone_fraction`` (n,) phi_i of the partial-volume particles (None: every particle
    full), read by a material that keeps it in its state (``initial_state``, e.g.
    :mod:`bonesph.sph.materials.crushable_bone`). ``c_ceiling`` [mm/s]: the largest wave
    speed a particle can reach as it stiffens (a crushable particle densified to full
    bone), so that the stable step is that of the stiffest state; c_max is the larger of
    it and c_sound's maximum.

    ``h_particle`` (n,) [mm]: each particle's smoothing length in a multi-resolution model
    (coarser particles where little happens, e.g. the resin jacket); None: every particle
    has ``h``. ``h`` is then the smallest, which sets the stable step (dt = cfl h / c_max,
    conservative for the larger particles) and the Verlet skin; a pair's kernel, support
    and viscosity use h_ij = (h_i + h_j) / 2, symmetric, so the pair forces stay equal and
    opposite (momentum conserved).
    """

    x0: np.ndarray
    volume0: np.ndarray
    rho0: np.ndarray
    mass: np.ndarray
    spacing_mm: float
    h: float
    materials: tuple[MaterialBlock, ...]
    n_state: int
    c_sound: np.ndarray
    settings: SolverSettings
    loading: Loading
    domain_lo: np.ndarray
    domain_hi: np.ndarray
    w_dp: float
    original_index: np.ndarray
    stress_scale: np.ndarray | None = None
    strain_scale: np.ndarray | None = None
    bone_fraction: np.ndarray | None = None
    c_ceiling: float = 0.0
    h_particle: np.ndarray | None = None
    constraints: Constraints = field(init=False, repr=False)
    c_max: float = field(init=False, repr=False)
    m_min: float = field(init=False, repr=False)
    indenter_params: np.ndarray | None = field(init=False, repr=False)
    c_sound32: np.ndarray = field(init=False, repr=False)
    motion: tuple = field(init=False, repr=False)
    indenter_axis: np.ndarray = field(init=False, repr=False)
    indenter_rim_mm: float = field(init=False, repr=False)
    hs64: np.ndarray = field(init=False, repr=False)
    hs32: np.ndarray = field(init=False, repr=False)

    def __post_init__(self) -> None:
        if self.stress_scale is None:
            object.__setattr__(self, "stress_scale", np.ones(self.n))
        if self.strain_scale is None:
            object.__setattr__(self, "strain_scale", np.ones(self.n))
        derived = {
            "constraints": Constraints.of(self.loading, self.n),
            "c_max": max(float(self.c_sound.max()) if self.n else 0.0, float(self.c_ceiling)),
            "m_min": float(self.mass.min()) if self.n else 0.0,
            "indenter_params": (np.ascontiguousarray(self.loading.indenter.pack(), dtype=np.float64)
                                if hasattr(self.loading.indenter, "pack") else None),
            "c_sound32": np.ascontiguousarray(self.c_sound, dtype=np.float32),
            "motion": self.loading.motion(),
            "indenter_axis": (np.asarray(self.loading.indenter.axis, dtype=np.float64)
                              if self.loading.indenter is not None else np.array([0.0, 0.0, 1.0])),
            "indenter_rim_mm": float(getattr(self.loading.indenter, "radius_mm", 0.0) or 0.0),
            "hs64": (np.full(self.n, self.h) if self.h_particle is None
                     else np.ascontiguousarray(self.h_particle, dtype=np.float64)),
        }
        derived["hs32"] = derived["hs64"].astype(np.float32)
        for k, v in derived.items():
            object.__setattr__(self, k, v)  # the frozen dataclass's own initialisation

    @property
    def n(self) -> int:
        """Number of particles."""
        return int(self.x0.shape[0])

    @property
    def multi_resolution(self) -> bool:
        """Whether the particles have different smoothing lengths (h_particle given)."""
        return self.h_particle is not None

    def smoothing_lengths(self, dtype) -> np.ndarray:
        """Each particle's smoothing length h_i [mm] (n,) in the state's dtype (all h for
        one resolution; the pair loops use h_ij = (h_i + h_j) / 2)."""
        return self.hs32 if np.dtype(dtype) == np.float32 else self.hs64

    def wave_speeds(self, dtype) -> np.ndarray:
        """The wave speeds [mm/s] in the state's dtype (float64 or float32)."""
        return self.c_sound32 if np.dtype(dtype) == np.float32 else self.c_sound


@dataclass(eq=False)
class State:
    """What a step advances (arrays are advanced in place; :meth:`copy` for checkpoints).

    Attributes:
        x: positions [mm] (n, 3) at t.
        v: velocities [mm/s] (n, 3) at t - dt/2 (leapfrog).
        rho: density [t/mm^3] (n,).
        sig: Cauchy stress [MPa] (n, 3, 3).
        mat: material internal variables (n, n_state) (e.g. equivalent plastic strain).
        acc: accelerations [mm/s^2] (n, 3) at t.
        f_contact: contact forces on the particles [N] (n, 3) at t.
        t: time [s]; step: step count; dt: last step [s].
        indenter_offset_mm: indenter displacement along its axis from its start [mm].
        indenter_speed: its speed along the axis over the last step [mm/s].
        indenter_velocity_mm_s: its velocity over the last step [mm/s] (3,), world frame.
        indenter_lateral_mm: its displacement across its axis [mm] (3,).
        indenter_segment: the motion segment it is in (:mod:`bonesph.sph.motion`);
            indenter_segment_t0 when that segment began [s]; indenter_path_mm the path
            of its fastest surface point (at least the reference speed) [mm].
        indenter_force_n: force the bone exerts on the indenter along -z, i.e. the
            indentation force (positive when pushing in) [N].
        indenter_angle_rad: the indenter's rotation about its axis [rad];
            indenter_omega_rad_s its angular speed over the last step [rad/s];
            indenter_torque_nmm: the bone's torque on it about its axis [N mm];
            indenter_force_vector_n: the bone's force on it [N] (3,) (its -z component
            is indenter_force_n for the +z axis).
        prescribed_force_n: total force the prescribed-velocity particles need to hold
            their velocity (the reaction of a loading platen) [N], (3,).
        energy: the ledger (ENERGY_TERMS) [mJ].
    """

    x: np.ndarray
    v: np.ndarray
    rho: np.ndarray
    sig: np.ndarray
    mat: np.ndarray
    acc: np.ndarray
    f_contact: np.ndarray
    t: float = 0.0
    step: int = 0
    dt: float = 0.0
    indenter_offset_mm: float = 0.0
    indenter_speed: float = 0.0
    indenter_force_n: float = 0.0
    n_contact: int = 0
    indenter_angle_rad: float = 0.0
    indenter_omega_rad_s: float = 0.0
    indenter_torque_nmm: float = 0.0
    indenter_force_vector_n: np.ndarray = field(default_factory=lambda: np.zeros(3))
    indenter_velocity_mm_s: np.ndarray = field(default_factory=lambda: np.zeros(3))
    indenter_lateral_mm: np.ndarray = field(default_factory=lambda: np.zeros(3))
    indenter_segment: int = 0
    indenter_segment_t0: float = 0.0
    indenter_path_mm: float = 0.0
    prescribed_force_n: np.ndarray = field(default_factory=lambda: np.zeros(3))
    energy: dict = field(default_factory=lambda: {k: 0.0 for k in ENERGY_TERMS})

    def copy(self) -> "State":
        """A deep copy (checkpoints, resume tests)."""
        kw = {k: (v.copy() if isinstance(v, np.ndarray) else v) for k, v in self.__dict__.items()}
        kw["energy"] = dict(self.energy)
        return State(**kw)


def build_model(positions: np.ndarray, *, spacing_mm: float, materials: list[tuple[str, ModuleType, Any, np.ndarray]],
                settings: SolverSettings = SolverSettings(), loading: Loading = Loading(),
                volumes: np.ndarray | None = None, domain_margin_mm: float | None = None,
                stress_scale: np.ndarray | None = None, strain_scale: np.ndarray | None = None,
                bone_fraction: np.ndarray | None = None, h_scale: np.ndarray | None = None) -> Model:
    """Assemble a :class:`Model` from particle positions and material assignments.

    Args:
        positions: particle centres [mm], (n, 3).
        spacing_mm: particle spacing dx [mm] (h = h_factor dx).
        materials: (name, module, params, indices) for each material; every particle in
            exactly one.
        settings: solver settings.
        loading: indenter and boundary conditions.
        volumes: particle volumes [mm^3] (default dx^3).
        domain_margin_mm: particles beyond the initial bounding box by more than this
            stop the run (default 20 spacings).
        stress_scale: each particle's stress scale s_i in (0, 1] (partial-volume
            particles; see :class:`Model`); default 1.
        strain_scale: each particle's strain scale r_i > 0 (a partial-volume strength
            exponent apart from the modulus's; see :class:`Model`); default 1.
        bone_fraction: each particle's bone fraction phi_i in (0, 1] (materials that
            crush read it; see :class:`Model`); default None (all full).
        h_scale: each particle's smoothing length over h = h_factor dx, >= 1 (a coarse
            particle of spacing k dx has k); default None (one resolution). Pass the
            coarse particles' volumes too.

    Particles are stored in the model in cell order (cells of the kernel support, raster
    z-y-x), so that neighbours sit close in memory; ``original_index[k]`` is the index in
    ``positions`` of the model's particle k, and all index sets (materials, loading) are
    renumbered accordingly.

    Raises:
        InputError: a particle in no material or in two; an indenter whose axis is more
            than 60 degrees from +z (the solver drives the indenter along its axis, into
            the specimen's open face at the bottom of -z: docs/conventions.md).
    """
    from bonesph.sph.kernels import kernel_reference

    if loading.indenter is not None:
        axis = np.asarray(getattr(loading.indenter, "axis", (0.0, 0.0, 1.0)), dtype=np.float64)
        if not axis[2] >= 0.5 - 1e-12:
            raise InputError(f"indenter axis {axis.tolist()} is more than 60 degrees from +z",
                             "rotate the specimen so that the indentation axis is near +z (docs/conventions.md)")

    x_in = np.asarray(positions, dtype=np.float64)
    n = x_in.shape[0]
    h = settings.h_factor * spacing_mm
    cell = np.floor((x_in - x_in.min(axis=0)) / (2.0 * h)).astype(np.int64)
    perm = np.lexsort((cell[:, 0], cell[:, 1], cell[:, 2]))  # model k <- input perm[k]
    rank = np.empty(n, dtype=np.int64)
    rank[perm] = np.arange(n)
    x0 = np.ascontiguousarray(x_in[perm])
    materials = [(name, module, params, np.sort(rank[np.asarray(idx, dtype=np.int64)]))
                 for name, module, params, idx in materials]
    loading = _renumber_loading(loading, rank)
    owner = np.full(n, -1)
    blocks = []
    n_state = 1
    for k, (name, module, params, idx) in enumerate(materials):
        idx = np.asarray(idx, dtype=np.int64)
        if np.any(owner[idx] >= 0):
            raise InputError(f"material {name!r}: some particles already belong to another material",
                             "give each particle exactly one material")
        owner[idx] = k
        blocks.append(MaterialBlock(name=name, module=module, params=params, packed=module.pack(params), idx=idx))
        radius = nonlocal_radius(blocks[-1])
        if radius > 2.0 * h * (1.0 + 1e-12):
            raise InputError(f"material {name!r}: nonlocal_radius_mm = {radius:g} reaches beyond the kernel support "
                             f"2h = {2.0 * h:g} mm at this particle spacing ({spacing_mm:g} mm), so the neighbour "
                             "lists cannot hold its average",
                             f"give a nonlocal radius of at most {2.0 * h:g} mm (2 x h_factor x spacing), or a coarser "
                             "spacing")
        n_state = max(n_state, int(module.N_STATE))
    if np.any(owner < 0):
        raise InputError(f"{int((owner < 0).sum())} particles have no material", "assign every particle a material")
    vol = np.full(n, spacing_mm**3) if volumes is None else np.asarray(volumes, dtype=np.float64)[perm]
    if stress_scale is None:
        scale = np.ones(n)
    else:
        scale = np.ascontiguousarray(np.asarray(stress_scale, dtype=np.float64)[perm])
        if scale.shape != (n,) or not np.all((scale > 0) & (scale <= 1)):
            raise InputError("the stress scale must be one value in (0, 1] per particle",
                             "give the partial-volume scale phi^k of each particle (phi > 0)")
    if strain_scale is None:
        strain = np.ones(n)
    else:
        strain = np.ascontiguousarray(np.asarray(strain_scale, dtype=np.float64)[perm])
        if strain.shape != (n,) or not np.all(np.isfinite(strain) & (strain > 0)):
            raise InputError("the strain scale must be one positive value per particle",
                             "give phi^(k (1 - rho)) of each particle (phi > 0)")
    rho0 = np.empty(n)
    c = np.empty(n)
    for b in blocks:
        rho0[b.idx] = b.params.density_t_per_mm3 * settings.mass_scaling
        c[b.idx] = b.params.wave_speed / np.sqrt(settings.mass_scaling) * np.sqrt(scale[b.idx] * strain[b.idx])
    phi = None
    c_top = 0.0
    if bone_fraction is not None:
        phi = np.ascontiguousarray(np.asarray(bone_fraction, dtype=np.float64)[perm])
        if phi.shape != (n,) or not np.all((phi > 0) & (phi <= 1)):
            raise InputError("the bone fraction must be one value in (0, 1] per particle",
                             "give each particle's group bone fraction (1 for resin and full bone)")
        for b in blocks:  # a particle that stiffens as it crushes: the step of its stiffest state
            grow = getattr(b.module, "max_stiffening", None)
            if grow is not None and b.idx.size:
                c_top = max(c_top, float(np.max(c[b.idx] * np.sqrt(grow(b.params, phi[b.idx])))))
    h_particle = None
    if h_scale is not None:
        hsc = np.asarray(h_scale, dtype=np.float64)
        if hsc.shape != (n,) or not np.all(np.isfinite(hsc) & (hsc >= 1.0)):
            raise InputError("the smoothing-length scale must be one value >= 1 per particle",
                             "give 1 for particles at the model's spacing and k for those of spacing k dx")
        if np.any(hsc > 1.0):
            if settings.artificial_stress_eps > 0 or settings.xsph_eps > 0:
                raise InputError("the artificial stress and XSPH are not available with particles of different "
                                 "sizes (their normalisation assumes one spacing)",
                                 "set [solver] artificial_stress_eps = 0 and xsph_eps = 0, or use one particle size")
            h_particle = np.ascontiguousarray(h * hsc[perm])
    w_dp = float(kernel_reference(settings.kernel, np.array([spacing_mm]), h)[0][0])
    margin = 20 * spacing_mm if domain_margin_mm is None else domain_margin_mm
    return Model(x0=x0, volume0=vol, rho0=rho0, mass=rho0 * vol, spacing_mm=float(spacing_mm), h=float(h),
                 materials=tuple(blocks), n_state=n_state, c_sound=c, settings=settings, loading=loading,
                 domain_lo=x0.min(axis=0) - margin, domain_hi=x0.max(axis=0) + margin, w_dp=w_dp,
                 original_index=perm, stress_scale=scale, strain_scale=strain, bone_fraction=phi, c_ceiling=c_top,
                 h_particle=h_particle)


def _renumber_loading(lo: Loading, rank: np.ndarray) -> Loading:
    """The loading with its particle index sets mapped to the model's order."""
    from dataclasses import replace

    def remap(idx, values=None):
        idx = np.asarray(idx, dtype=np.int64)
        new = rank[idx]
        order = np.argsort(new)
        if values is None:
            return new[order], None
        values = np.asarray(values)
        if values.ndim == 2 and values.shape[0] == idx.size:
            values = values[order]
        return new[order], values

    fixed, _ = remap(lo.fixed)
    pres, pvel = remap(lo.prescribed, lo.prescribed_velocity)
    rol, raxes = remap(lo.roller, lo.roller_axes)
    rmu = np.asarray(lo.roller_friction, dtype=np.float64)
    if rmu.ndim == 1 and rmu.size == lo.roller.size:  # one coefficient per roller: in the rollers' new order
        rmu = rmu[np.argsort(rank[np.asarray(lo.roller, dtype=np.int64)])]
    return replace(lo, fixed=fixed, prescribed=pres, prescribed_velocity=pvel, roller=rol, roller_axes=raxes,
                   roller_friction=rmu)

"""Softened von Mises elastoplasticity: the bone of the reference study.

Kulper et al., J. Orthop. Res. 2017 (doi 10.1002/jor.23734), section "Material": small
strain elastoplasticity sigma = C : (eps - eps_p) with the von Mises yield function

    f(sigma, k) = sqrt(J2(s)) - r(k) <= 0,    J2 = s : s / 2,  s = dev(sigma),

associated flow deps_p = dgamma df/dsigma and the accumulated equivalent plastic strain

    dk = sqrt(2/3 deps_p : deps_p)

as the only internal variable. r(k) = sigma_u(k) / sqrt(3), where sigma_u(k) is the
uniaxial flow stress read from a uniaxial stress - total strain curve (eps_i, sigma_i):
in uniaxial stress the plastic strain is k, so each table point maps exactly to
(k_i = eps_i - sigma_i / E, sigma_i), and sigma_u is piecewise linear in k between these
points (both eps and sigma are linear along a segment) and constant beyond the last.

Default curve (SPEC section 3; *assumption*, the paper's figure is not available):
E = 300 MPa, nu = 0.3, linear to f_y = 5 MPa at eps_y = f_y / E, linear softening to
f_r = 1 MPa at eps_f = 0.5, then constant f_r.

Stress update (one explicit step): Jaumann rotation and elastic trial as in
:mod:`bonesph.sph.materials.elastic`, then the radial return of Simo & Hughes,
*Computational Inelasticity* (1998), box 3.2, generalised to piecewise-linear hardening:
with q = sqrt(3/2 s : s) = sqrt(3 J2) (von Mises equivalent stress),

    q_tr > sigma_u(k):  solve  q_tr - 3 G dk = sigma_u(k + dk)  for dk >= 0,
    s = s_tr (1 - 3 G dk / q_tr),   k <- k + dk,
    dissipation sigma : deps_p = q dk   (q the returned equivalent stress).

The equation is linear on each segment of the table, of slope H = dsigma_u/dk; it has one
root when 3 G + H > 0 on every segment (softening H < 0 included), which the parameter
class checks.

Packed parameter vector (float64, see :func:`pack`), m = number of table points::

    p[0] E, p[1] nu, p[2] rho [t/mm^3], p[3] lambda, p[4] G      (as in elastic)
    p[5]             m (stored as a float)
    p[6 : 6+m]       k_0 = 0 < k_1 < ... < k_{m-1}   equivalent plastic strain [-]
    p[6+m : 6+2m]    sigma_0 ... sigma_{m-1}          uniaxial flow stress [MPa]

State per particle: ``state[0]`` = k (start at 0).

Nonlocal softening (``nonlocal_radius_mm = R > 0``; off by default): a softening law
written per particle localises into bands one particle wide, so the energy a band
dissipates, and the force after the peak, fall with the particle spacing. With R the flow
stress is read at the nonlocal strain instead of the particle's own,

    sigma_u(kbar + dk),   kbar_i = sum_j a_ij V_j k_j / sum_j a_ij V_j,
    a_ij = (1 - r_ij^2 / R^2)^2 for r_ij < R

over i and its neighbours of the same material (the bell weight of Bazant & Jirasek 2002,
J Eng Mech 128:1119; nonlocal plasticity in the sense of Stromberg & Ristinmaa 1996,
Comput Methods Appl Mech Engrg 136:127), so a band cannot be thinner than about R
whatever the spacing. The return above is unchanged: the step hands the law kbar as its
k and adds the returned increment dk to the particle's own k (the solver's backends,
``nonlocal_average`` / ``nonlocal_swap``); k stays the local strain in the state and in
the output. The average runs over the SPH neighbour rows, so R <= 2h (the model refuses
more). With R below the particle spacing no neighbour is inside R and the law is local.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from bonesph.errors import InputError
from bonesph.sph.materials.elastic import (
    N_BASE,
    P_LAMBDA,
    P_SHEAR,
    _IsotropicMixin,
    check_elastic_constants,
    jaumann_elastic_trial,
    jaumann_trial,
    scaled_deviator,
    store_stress,
    von_mises_split,
)
from bonesph.sph.materials.loops import MaterialLoops
from bonesph.sph.retarget import device_function

__all__ = [
    "SoftenedVonMisesParams",
    "N_STATE",
    "pack",
    "stress_update_point",
    "compiled_point",
    "update_range",
    "stress_update_reference",
    "check_hardening_slopes",
    "nonlocal_strain_reference",
]

#: Internal variables per particle: [k], the accumulated equivalent plastic strain.
N_STATE = 1
#: Offsets of the packed hardening table after the common prefix (module docstring):
#: its number of points m, then k_0..k_{m-1} and sigma_0..sigma_{m-1}.
P_TABLE_SIZE = N_BASE
P_TABLE = N_BASE + 1

_OWNER = "SoftenedVonMisesParams"


def check_hardening_slopes(plastic_strain, flow_stress, shear_modulus_mpa: float,
                           owner: str = _OWNER) -> None:
    """Raise :class:`InputError` unless the table k -> sigma_u(k) gives a unique return.

    Needs k strictly increasing and, on every segment, 3 G + H > 0 with
    H = (sigma_{i+1} - sigma_i) / (k_{i+1} - k_i). (A table built from a total-strain
    curve whose strain increases always has H > -E > -3 G, so this binds only for tables
    given in plastic strain.)

    Args:
        plastic_strain: k_i [-], shape (m,).
        flow_stress: sigma_i [MPa], shape (m,).
        shear_modulus_mpa: G [MPa].
        owner: name used in the message.
    """
    k = np.asarray(plastic_strain, dtype=np.float64)
    s = np.asarray(flow_stress, dtype=np.float64)
    dk = np.diff(k)
    bad = np.flatnonzero(~(dk > 0))
    if bad.size:
        i = int(bad[0])
        raise InputError(
            f"{owner}: the equivalent plastic strain does not increase between table points "
            f"{i} and {i + 1} (k = {k[i]:.6g}, {k[i + 1]:.6g}): the uniaxial curve rises at "
            f"or faster than E there, which is elastic, not plastic",
            "make the stress rise more slowly than Young's modulus after the yield point")
    h = np.diff(s) / dk
    bad = np.flatnonzero(~(3.0 * shear_modulus_mpa + h > 0))
    if bad.size:
        i = int(bad[0])
        raise InputError(
            f"{owner}: the flow stress falls too steeply between table points {i} and {i + 1}: "
            f"hardening slope H = {h[i]:.6g} MPa with 3 G = {3.0 * shear_modulus_mpa:.6g} MPa "
            f"gives 3 G + H <= 0, so the radial return has no unique solution",
            "make the softening more gradual (H > -3 G) or spread the drop over more strain")


def _check_curve(strain: np.ndarray, stress: np.ndarray, e: float, g: float) -> None:
    """Validate a (total strain, uniaxial stress) table that starts at the yield point."""
    if strain.size == 0:
        raise InputError(f"{_OWNER}: the stress-strain table is empty",
                         "give at least the yield point (f_y / E, f_y)")
    if not (np.all(np.isfinite(strain)) and np.all(np.isfinite(stress))):
        raise InputError(f"{_OWNER}: the stress-strain table holds NaN or infinite values",
                         "give finite strains [-] and stresses [MPa]")
    if not stress[0] > 0:
        raise InputError(f"{_OWNER}: the table's first stress (the yield stress) is "
                         f"{stress[0]:.6g} MPa, not positive",
                         "start the table at the yield point (f_y / E, f_y) with f_y > 0")
    if np.any(stress < 0):
        i = int(np.flatnonzero(stress < 0)[0])
        raise InputError(f"{_OWNER}: table stress {i} is negative ({stress[i]:.6g} MPa)",
                         "give the curve as tension-positive magnitudes; von Mises is "
                         "symmetric, so the same curve serves compression")
    eps_y = stress[0] / e
    if abs(strain[0] - eps_y) > 1e-6 * eps_y:
        raise InputError(
            f"{_OWNER}: the table starts at strain {strain[0]:.9g}, but its stress "
            f"{stress[0]:.6g} MPa over E = {e:.6g} MPa is the yield strain {eps_y:.9g}",
            "start the table at the yield point (f_y / E, f_y): leave out the origin and the "
            "elastic part, and make E match the curve's initial slope")
    bad = np.flatnonzero(~(np.diff(strain) > 0))
    if bad.size:
        i = int(bad[0])
        raise InputError(
            f"{_OWNER}: the table's strain does not increase from point {i} to {i + 1} "
            f"({strain[i]:.6g} -> {strain[i + 1]:.6g})",
            "sort the table by strain; each strain must be larger than the one before")
    check_hardening_slopes(strain - stress / e, stress, g)


@dataclass(frozen=True, kw_only=True)
class SoftenedVonMisesParams(_IsotropicMixin):
    """Von Mises elastoplasticity with a tabulated (softening) uniaxial curve.

    Without ``curve`` the uniaxial curve is: linear elastic to (f_y / E, f_y), linear to
    (fracture_strain, residual_stress_mpa), then constant. With ``curve`` it is linear to
    the table's first point, then the table, then constant; the three scalar curve fields
    must then match the table (first stress, last strain, last stress): build it with
    :meth:`from_table`, which sets them.

    Args:
        youngs_modulus_mpa: E [MPa] (study: 300).
        poisson_ratio: nu [-] (study: 0.3).
        density_t_per_mm3: rho [t/mm^3] (*assumption* 1.9e-9, i.e. 1.9 g/cm^3).
        yield_stress_mpa: uniaxial yield stress f_y [MPa] (study: 5).
        fracture_strain: total strain eps_f where the softening ends [-] (study: 0.5).
        residual_stress_mpa: flow stress f_r beyond eps_f [MPa] (study: 1).
        curve: optional table of (total strain [-], uniaxial stress [MPa]) points,
            starting at the yield point (f_y / E, f_y), strain increasing.
        nonlocal_radius_mm: R [mm] of the nonlocal softening (module docstring); 0 =
            local (the study's law).

    Raises:
        InputError: for a non-positive modulus, density or yield stress, nu outside
            (-1, 0.5), eps_f <= eps_y, a negative stress, a table whose strain does not
            increase, does not start at the yield point, rises at or above E, or falls so
            steeply that 3 G + H <= 0.
    """

    youngs_modulus_mpa: float = 300.0
    poisson_ratio: float = 0.3
    density_t_per_mm3: float = 1.9e-9
    yield_stress_mpa: float = 5.0
    fracture_strain: float = 0.5
    residual_stress_mpa: float = 1.0
    curve: tuple[tuple[float, float], ...] | None = None
    nonlocal_radius_mm: float = 0.0

    def __post_init__(self) -> None:
        r = self.nonlocal_radius_mm
        if not (math.isfinite(r) and r >= 0):
            raise InputError(f"{_OWNER}: nonlocal_radius_mm = {r!r} is not a length >= 0",
                             "give the radius of the nonlocal softening in mm, or 0 for the local law")
        e = self.youngs_modulus_mpa
        check_elastic_constants(e, self.poisson_ratio, self.density_t_per_mm3, _OWNER)
        fy, ef, fr = self.yield_stress_mpa, self.fracture_strain, self.residual_stress_mpa
        if not (math.isfinite(fy) and fy > 0):
            raise InputError(f"{_OWNER}: yield_stress_mpa = {fy!r} is not a positive number",
                             "give the uniaxial yield stress in MPa, e.g. 5")
        if not (math.isfinite(fr) and fr >= 0):
            raise InputError(f"{_OWNER}: residual_stress_mpa = {fr!r} is negative or not finite",
                             "give the residual flow stress in MPa (>= 0), e.g. 1")
        if not math.isfinite(ef):
            raise InputError(f"{_OWNER}: fracture_strain = {ef!r} is not finite",
                             "give the strain where softening ends, e.g. 0.5")
        if self.curve is None:
            if not ef > fy / e:
                raise InputError(
                    f"{_OWNER}: fracture_strain = {ef:.6g} is not beyond the yield strain "
                    f"f_y / E = {fy / e:.6g}",
                    "give a fracture strain larger than yield_stress_mpa / youngs_modulus_mpa")
            strain, stress = self.curve_points
            _check_curve(strain, stress, e, self.shear_modulus)
            return
        table = np.asarray(self.curve, dtype=np.float64)
        if table.ndim != 2 or table.shape[1] != 2:
            raise InputError(f"{_OWNER}: curve has shape {table.shape}, not (m, 2)",
                             "give curve as a sequence of (total strain, stress [MPa]) pairs")
        object.__setattr__(self, "curve", tuple((float(a), float(b)) for a, b in table))
        _check_curve(table[:, 0], table[:, 1], e, self.shear_modulus)
        for name, have, want in (("yield_stress_mpa", fy, table[0, 1]),
                                 ("fracture_strain", ef, table[-1, 0]),
                                 ("residual_stress_mpa", fr, table[-1, 1])):
            if not math.isclose(have, want, rel_tol=1e-12, abs_tol=0.0):
                raise InputError(
                    f"{_OWNER}: {name} = {have:.6g} disagrees with the curve ({want:.6g})",
                    "build the parameters with SoftenedVonMisesParams.from_table(...), which "
                    "takes these values from the table")

    @classmethod
    def from_table(cls, strain, stress, *, youngs_modulus_mpa: float, poisson_ratio: float,
                   density_t_per_mm3: float) -> SoftenedVonMisesParams:
        """Parameters from a uniaxial stress - total strain table.

        Args:
            strain: total uniaxial strains [-], increasing, strain[0] = stress[0] / E.
            stress: uniaxial stresses [MPa] (magnitudes, >= 0; stress[0] is f_y).
            youngs_modulus_mpa: E [MPa].
            poisson_ratio: nu [-].
            density_t_per_mm3: rho [t/mm^3].
        """
        strain = np.atleast_1d(np.asarray(strain, dtype=np.float64))
        stress = np.atleast_1d(np.asarray(stress, dtype=np.float64))
        if strain.ndim != 1 or strain.shape != stress.shape or strain.size == 0:
            raise InputError(f"{_OWNER}: strain and stress tables have shapes {strain.shape} "
                             f"and {stress.shape}",
                             "give two 1-D sequences of the same, non-zero length")
        check_elastic_constants(youngs_modulus_mpa, poisson_ratio, density_t_per_mm3, _OWNER)
        _check_curve(strain, stress, youngs_modulus_mpa,
                     youngs_modulus_mpa / (2.0 * (1.0 + poisson_ratio)))
        return cls(youngs_modulus_mpa=youngs_modulus_mpa, poisson_ratio=poisson_ratio,
                   density_t_per_mm3=density_t_per_mm3, yield_stress_mpa=float(stress[0]),
                   fracture_strain=float(strain[-1]), residual_stress_mpa=float(stress[-1]),
                   curve=tuple(zip(strain.tolist(), stress.tolist())))

    @classmethod
    def from_hardening_table(cls, plastic_strain, flow_stress, *, youngs_modulus_mpa: float,
                             poisson_ratio: float,
                             density_t_per_mm3: float) -> SoftenedVonMisesParams:
        """Parameters from flow stress versus accumulated equivalent plastic strain k.

        Converted to the uniaxial curve eps_i = k_i + sigma_i / E (exact in uniaxial
        stress) after checking 3 G + H > 0.

        Args:
            plastic_strain: k_i [-], starting at 0, increasing.
            flow_stress: sigma_u(k_i) [MPa].
            youngs_modulus_mpa: E [MPa].
            poisson_ratio: nu [-].
            density_t_per_mm3: rho [t/mm^3].
        """
        check_elastic_constants(youngs_modulus_mpa, poisson_ratio, density_t_per_mm3, _OWNER)
        k = np.atleast_1d(np.asarray(plastic_strain, dtype=np.float64))
        s = np.atleast_1d(np.asarray(flow_stress, dtype=np.float64))
        if k.ndim != 1 or k.shape != s.shape or k.size == 0 or k[0] != 0:
            raise InputError(f"{_OWNER}: the hardening table must be two 1-D sequences of the "
                             f"same length starting at plastic strain 0",
                             "give (k_i, sigma_i) with k_0 = 0 and sigma_0 the yield stress")
        g = youngs_modulus_mpa / (2.0 * (1.0 + poisson_ratio))
        check_hardening_slopes(k, s, g)
        return cls.from_table(k + s / youngs_modulus_mpa, s,
                              youngs_modulus_mpa=youngs_modulus_mpa, poisson_ratio=poisson_ratio,
                              density_t_per_mm3=density_t_per_mm3)

    @classmethod
    def perfectly_plastic(cls, *, yield_stress_mpa: float = 5.0,
                          youngs_modulus_mpa: float = 300.0, poisson_ratio: float = 0.3,
                          density_t_per_mm3: float = 1.9e-9) -> SoftenedVonMisesParams:
        """Constant flow stress sigma_u(k) = f_y (a one-point table at the yield point)."""
        if not (math.isfinite(yield_stress_mpa) and yield_stress_mpa > 0):
            raise InputError(f"{_OWNER}: yield_stress_mpa = {yield_stress_mpa!r} is not a "
                             f"positive number", "give the yield stress in MPa, e.g. 5")
        return cls.from_table([yield_stress_mpa / youngs_modulus_mpa], [yield_stress_mpa],
                              youngs_modulus_mpa=youngs_modulus_mpa, poisson_ratio=poisson_ratio,
                              density_t_per_mm3=density_t_per_mm3)

    @property
    def curve_points(self) -> tuple[np.ndarray, np.ndarray]:
        """The uniaxial table (total strain [-], stress [MPa]) from the yield point on."""
        if self.curve is None:
            fy, e = self.yield_stress_mpa, self.youngs_modulus_mpa
            return (np.array([fy / e, self.fracture_strain]),
                    np.array([fy, self.residual_stress_mpa]))
        t = np.asarray(self.curve, dtype=np.float64)
        return t[:, 0].copy(), t[:, 1].copy()

    @property
    def hardening_table(self) -> tuple[np.ndarray, np.ndarray]:
        """(k_i = eps_i - sigma_i / E with k_0 = 0 [-], sigma_i [MPa]), as packed."""
        strain, stress = self.curve_points
        k = strain - stress / self.youngs_modulus_mpa
        k[0] = 0.0
        return k, stress

    def flow_stress(self, k) -> np.ndarray:
        """Uniaxial flow stress sigma_u(k) [MPa] at accumulated plastic strain k [-].

        Piecewise linear through the :attr:`hardening_table`, constant beyond its ends.
        """
        kt, st = self.hardening_table
        return np.interp(np.asarray(k, dtype=np.float64), kt, st)


def pack(params: SoftenedVonMisesParams) -> np.ndarray:
    """The float64 vector [E, nu, rho, lambda, G, m, k_0..k_{m-1}, sigma_0..sigma_{m-1}].

    Args:
        params: the material.

    Returns:
        shape (6 + 2 m,), float64; cast it for a float32 run.
    """
    k, s = params.hardening_table
    head = [params.youngs_modulus_mpa, params.poisson_ratio, params.density_t_per_mm3,
            params.lame_lambda, params.shear_modulus, float(k.size)]
    assert len(head) == N_BASE + 1
    return np.concatenate([np.array(head), k, s]).astype(np.float64)


@device_function
def flow_stress_at(p, k):
    """The uniaxial flow stress sigma_u(k) of the packed table (:func:`pack`) and the
    segment j it lies on (k_j <= k < k_{j+1}; m - 1 past the last point)."""
    m = int(p[P_TABLE_SIZE])
    kb = P_TABLE
    sb = P_TABLE + m
    j = 0
    while j < m - 1 and p[kb + j + 1] <= k:
        j += 1
    if j < m - 1:
        r = p[sb + j] + (p[sb + j + 1] - p[sb + j]) / (p[kb + j + 1] - p[kb + j]) * (k - p[kb + j])
    else:
        r = p[sb + m - 1]
    return r, j


@device_function
def radial_return(p, k, j, q, g3):
    """The von Mises return from q = q_tr > sigma_u(k) (k on segment j): the root dk of
    q - 3 G dk = sigma_u(k + dk) (g3 = 3 G), and the returned q - 3 G dk. The equation
    is linear on each segment; walk on while the root lies past the segment's end
    (g(dk) = q - 3 G dk - sigma_u(k + dk) decreases)."""
    m = int(p[P_TABLE_SIZE])
    kb = P_TABLE
    sb = P_TABLE + m
    dk = 0.0
    while j < m - 1:
        h = (p[sb + j + 1] - p[sb + j]) / (p[kb + j + 1] - p[kb + j])
        dk = (q - p[sb + j] - h * (k - p[kb + j])) / (g3 + h)
        if k + dk <= p[kb + j + 1]:
            break
        j += 1
    if j == m - 1:
        dk = (q - p[sb + m - 1]) / g3
    return dk, q - g3 * dk


def stress_update_point(sig, D, Wsp, dt, state, p):
    """One explicit elastoplastic step at one particle, in place (radial return).

        sigma_tr = sigma + dt (W sigma - sigma W) + lambda tr(D dt) I + 2 G D dt
        q_tr = sqrt(3/2 s_tr : s_tr)
        if q_tr > sigma_u(k): q_tr - 3 G dk = sigma_u(k + dk), segment by segment,
                              s = s_tr (1 - 3 G dk / q_tr), k <- k + dk

    (Simo & Hughes 1998, box 3.2, with piecewise-linear sigma_u.) Written for numba: the
    same function compiles with ``numba.njit`` and as a CUDA device function; it
    allocates nothing and raises nothing. ``sig`` is read as symmetric; ``D`` and ``Wsp``
    are symmetrised / skew-symmetrised on the fly. With float32 arrays the Python
    literals (0.5, 2.0, 3.0) and a float64 ``dt`` promote the arithmetic to float64;
    results are stored back in the arrays' type.

    Args:
        sig: Cauchy stress at the start of the step, overwritten with the end-of-step
            stress [MPa], shape (3, 3), tension positive.
        D: rate of deformation sym(L) [1/s], shape (3, 3).
        Wsp: spin skew(L) [1/s], shape (3, 3).
        dt: time step [s].
        state: [k], updated in place, shape (N_STATE,).
        p: packed parameters, see :func:`pack`.

    Returns:
        Plastic dissipation of the step per unit volume, sigma : deps_p = q dk
        [MPa = mJ/mm^3].
    """
    lam = p[P_LAMBDA]
    g2 = p[P_SHEAR] + p[P_SHEAR]
    g3 = g2 + p[P_SHEAR]
    s00, s11, s22, s01, s02, s12 = jaumann_trial(sig, D, Wsp, dt, lam, g2)
    # Deviator of the trial stress and its von Mises equivalent q = sqrt(3 J2).
    mean, d00, d11, d22, q = von_mises_split(s00, s11, s22, s01, s02, s12)
    diss = 0.0
    k = state[0]
    r, j = flow_stress_at(p, k)
    if q > r:
        dk, qn = radial_return(p, k, j, q, g3)
        s00, s11, s22, s01, s02, s12 = scaled_deviator(mean, qn / q, d00, d11, d22, s01, s02, s12)
        state[0] = k + dk
        diss = qn * dk
    store_stress(sig, s00, s11, s22, s01, s02, s12)
    return diss


# --- compiled versions, built on first use (bonesph.sph.materials.loops) -----------

_LOOPS = MaterialLoops(stress_update_point, N_STATE, "softened_von_mises")
#: ``numba.njit(inline='never', cache=True)(stress_update_point)``, built once.
compiled_point = _LOOPS.compiled_point
#: Apply :func:`stress_update_point` to the particles ``idx`` in place (parallel numba
#: loop; serial for small index sets). Returns the sum of ``diss[idx]`` [MPa].
update_range = _LOOPS.update_range


# --- NumPy reference ----------------------------------------------------------------

def stress_update_reference(sig, D, Wsp, dt, state, params: SoftenedVonMisesParams):
    """Plain NumPy version of :func:`stress_update_point` for n particles (the test oracle).

    The return is found differently from the compiled kernel: by bisection of the
    consistency condition g(dk) = q_tr - 3 G dk - sigma_u(k + dk) = 0 on
    [0, q_tr / (3 G)] (g decreases since 3 G + H > 0; g(q_tr / 3G) = -sigma_u <= 0), with
    sigma_u evaluated by ``np.interp``, iterated until the bracket stops shrinking.

    Args:
        sig: stresses at the start of the step [MPa], shape (n, 3, 3) (not modified).
        D: rates of deformation [1/s], shape (n, 3, 3).
        Wsp: spins [1/s], shape (n, 3, 3).
        dt: time step [s].
        state: internal variables, shape (n, N_STATE), column 0 = k (not modified).
        params: the material.

    Returns:
        (sig_new (n, 3, 3) [MPa], state_new (n, N_STATE), diss (n,) [MPa]), float64.
    """
    g = params.shear_modulus
    trial = jaumann_elastic_trial(sig, D, Wsp, dt, params.lame_lambda, g)
    state_new = np.array(state, dtype=np.float64, copy=True)
    k = state_new[:, 0]
    kt, st = params.hardening_table
    mean = np.einsum("nii->n", trial) / 3.0
    dev = trial - mean[:, None, None] * np.eye(3)
    q = np.sqrt(1.5 * np.einsum("nij,nij->n", dev, dev))
    plastic = q > np.interp(k, kt, st)
    lo = np.zeros_like(q)
    hi = np.where(plastic, q / (3.0 * g), 0.0)
    for _ in range(2000):
        mid = 0.5 * (lo + hi)
        above = q - 3.0 * g * mid - np.interp(k + mid, kt, st) > 0
        new_lo = np.where(above, mid, lo)
        new_hi = np.where(above, hi, mid)
        if np.array_equal(new_lo, lo) and np.array_equal(new_hi, hi):
            break
        lo, hi = new_lo, new_hi
    dk = np.where(plastic, 0.5 * (lo + hi), 0.0)
    qn = q - 3.0 * g * dk
    scale = np.where(plastic, qn / np.where(plastic, q, 1.0), 1.0)
    new = mean[:, None, None] * np.eye(3) + scale[:, None, None] * dev
    state_new[:, 0] = k + dk
    return new, state_new, qn * dk


def nonlocal_strain_reference(x, kappa, volumes, radius_mm: float):
    """Plain NumPy / SciPy version of the nonlocal strain (module docstring) for the test
    oracle: every pair closer than R from a k-d tree (not the solver's neighbour rows),
    kbar_i = sum_j a_ij V_j k_j / sum_j a_ij V_j with a_ij = (1 - r_ij^2 / R^2)^2, i
    included (a_ii = 1).

    Args:
        x: positions [mm], shape (n, 3).
        kappa: accumulated plastic strain k, shape (n,).
        volumes: particle volumes [mm^3], shape (n,).
        radius_mm: R > 0.

    Returns:
        kbar, shape (n,), float64.
    """
    from scipy.spatial import cKDTree

    x = np.asarray(x, dtype=np.float64)
    kappa = np.asarray(kappa, dtype=np.float64)
    vol = np.asarray(volumes, dtype=np.float64)
    pairs = cKDTree(x).query_pairs(radius_mm, output_type="ndarray")
    pairs = pairs[np.einsum("ij,ij->i", x[pairs[:, 0]] - x[pairs[:, 1]], x[pairs[:, 0]] - x[pairs[:, 1]])
                  < radius_mm * radius_mm]
    i, j = np.concatenate([pairs[:, 0], pairs[:, 1]]), np.concatenate([pairs[:, 1], pairs[:, 0]])
    r2 = np.einsum("ij,ij->i", x[i] - x[j], x[i] - x[j])
    a = (1.0 - r2 / radius_mm**2) ** 2 * vol[j]
    num = vol * kappa + np.bincount(i, weights=a * kappa[j], minlength=x.shape[0])
    den = vol + np.bincount(i, weights=a, minlength=x.shape[0])
    return num / den

"""The verification cases of ``bonesph verify`` (issue 3's list), each with its reference
equation. ``quick`` selects the resolution: quick runs all finish in a few minutes on a
2-core machine; the full ones refine.
"""

from __future__ import annotations

import math

import numpy as np

from bonesph.sph.model import Loading
from bonesph.sph.settings import SolverSettings
from bonesph.sph.solver import initial_state, step
from bonesph.verification.framework import CaseResult, check, register
from bonesph.verification.setups import lattice, quasi_static_settings, single_material_model

__all__: list[str] = []

E_BONE = 300.0
NU_BONE = 0.3
RHO_BONE = 1.9e-9


def _elastic(E=E_BONE, nu=NU_BONE, rho=RHO_BONE):
    from bonesph.sph.materials import elastic

    return elastic, elastic.ElasticParams(youngs_modulus_mpa=E, poisson_ratio=nu, density_t_per_mm3=rho)


# --------------------------------------------------------------------------------------
# 1. kernel: partition of unity, linear gradient, neighbour search
# --------------------------------------------------------------------------------------
@register("kernel")
def kernel_case(quick: bool) -> list[CaseResult]:
    """Partition of unity sum_j V_j W_ij = 1 in a lattice interior; with the correction the
    gradient of a linear field is exact; cell-list neighbours equal brute force."""
    from bonesph.sph import _cpu
    from bonesph.sph.kernels import KERNEL_IDS, kernel_reference
    from bonesph.sph.neighbours import build_neighbours, neighbours_reference

    out = []
    dx = 0.1
    x = lattice(12, 12, 12, dx)
    centre = np.argmin(((x - 0.6) ** 2).sum(axis=1))
    for kind in ("cubic", "wendland_c2"):
        h = 1.2 * dx
        nl = build_neighbours(x, h, KERNEL_IDS[kind])
        w0 = kernel_reference(kind, np.zeros(1), h)[0][0]
        s = (w0 + nl.w[nl.start[centre]:nl.start[centre + 1]].sum()) * dx**3
        # The lattice sum is a midpoint quadrature of int W dV = 1. At h = 1.2 dx (support
        # 2.4 dx) it is 0.1 % off for the cubic spline and 1.7 % for Wendland C2, whose
        # wider bell is sampled more coarsely; both errors fall fast with h/dx. Tolerance 2 %.
        out.append(check(f"kernel_partition_of_unity_{kind}", s, 1.0, 0.02, "sum_j V_j W_ij, lattice interior"))
    rng = np.random.default_rng(0)
    xp = x + rng.uniform(-0.15, 0.15, x.shape) * dx
    h = 1.2 * dx
    nl = build_neighbours(xp, h, 0)
    n = len(xp)
    m = np.full(n, dx**3)
    rho = np.ones(n)
    C = np.empty((n, 3, 3))
    active = np.empty(n)
    _cpu.correction_matrices(xp, m, rho, nl.start, nl.j, nl.gw, 1e-3, C, active)
    A = np.array([[1.0, 2.0, 0.5], [0.3, -1.0, 2.0], [0.0, 0.4, 1.5]])
    L = np.empty((n, 3, 3))
    _cpu.velocity_gradient(xp, xp @ A.T, m, rho, nl.start, nl.j, nl.gw, C, True, L)
    err = float(np.abs(L - A).max() / np.abs(A).max())
    # Corrected gradient of a linear field is exact: only round-off remains.
    out.append(check("kernel_linear_gradient_corrected", err, 0.0, 1e-10,
                     "max |L - A| / |A| on a perturbed lattice, all particles incl. surfaces", absolute=True))
    ref = neighbours_reference(xp, h)
    bad = sum(set(nl.j[nl.start[i]:nl.start[i + 1]].tolist()) != ref[i] for i in range(n))
    out.append(check("neighbours_vs_kdtree", bad, 0, 0, "particles whose neighbour sets differ", absolute=True))
    return out


# --------------------------------------------------------------------------------------
# 2. P-wave speed in a laterally confined column
# --------------------------------------------------------------------------------------
@register("p_wave")
def p_wave_case(quick: bool) -> list[CaseResult]:
    """Front speed of a compression wave: c = sqrt((K + 4G/3) / rho) (uniaxial strain)."""
    module, par = _elastic()
    dx = 0.1 if quick else 0.05
    nz = int(round(12.0 / dx))
    x = lattice(6, 6, nz, dx)
    n = len(x)
    v0 = 100.0
    drive = np.flatnonzero(x[:, 2] < dx)
    lo = Loading(prescribed=drive, prescribed_velocity=np.array([0.0, 0.0, v0]), roller=np.arange(n),
                 roller_axes=np.array([True, True, False]))
    model = single_material_model(x, dx, module, par, loading=lo,
                                  settings=SolverSettings(kernel_correction=True, av_alpha=0.0,
                                                          artificial_stress_eps=0.0))
    st = initial_state(model)
    c = par.wave_speed
    stations = (3.0, 9.0)
    xs = model.x0
    sel = [np.flatnonzero((np.abs(xs[:, 2] - s) < dx / 2) & (np.abs(xs[:, 0] - 0.3) < 0.11)
                          & (np.abs(xs[:, 1] - 0.3) < 0.11)) for s in stations]
    arrival = [None, None]
    prev = [0.0, 0.0]
    t_prev = 0.0
    while st.t < 11.0 / c and None in arrival:
        step(model, st)
        for k, s in enumerate(sel):
            vz = float(st.v[s, 2].mean())
            if arrival[k] is None and vz >= 0.5 * v0:
                # arrival = where the front's mid-height passes (linear in time)
                arrival[k] = t_prev + (0.5 * v0 - prev[k]) / (vz - prev[k]) * (st.t - t_prev)
            prev[k] = vz
        t_prev = st.t
    measured = (stations[1] - stations[0]) / (arrival[1] - arrival[0])
    return [check("p_wave_speed", measured, c, 0.03, f"mm/s; column 6x6x{nz}, dx {dx} mm, corrected kernel")]


# --------------------------------------------------------------------------------------
# 3. uniaxial-strain compression, perfect plasticity
# --------------------------------------------------------------------------------------
@register("uniaxial_strain_plastic")
def uniaxial_strain_case(quick: bool) -> list[CaseResult]:
    """Confined compression of a perfectly plastic von Mises column.

    Elastic slope d sigma_zz / d eps = K + 4G/3; yield at |sigma_zz| = f_y (1 - nu)/(1 - 2 nu);
    post-yield slope K (the deviatoric stress is capped, only the mean stress grows).
    """
    from bonesph.sph.materials import softened_von_mises as svm

    fy = 5.0
    par = svm.SoftenedVonMisesParams.perfectly_plastic(yield_stress_mpa=fy, youngs_modulus_mpa=E_BONE,
                                                       poisson_ratio=NU_BONE, density_t_per_mm3=RHO_BONE)
    dx = 0.1
    nz = 20 if quick else 40
    x = lattice(4, 4, nz, dx)
    n = len(x)
    H = nz * dx
    top = np.flatnonzero(x[:, 2] < dx)
    bottom = np.flatnonzero(x[:, 2] > H - dx)
    eps_end = 0.06
    t_transit = H / par.wave_speed
    T = (60 if quick else 200) * t_transit
    v = eps_end * H / T
    lo = Loading(prescribed=top, prescribed_velocity=np.array([0.0, 0.0, v]), fixed=bottom,
                 roller=np.arange(n), roller_axes=np.array([True, True, False]))
    model = single_material_model(x, dx, svm, par, loading=lo, settings=quasi_static_settings())
    st = initial_state(model)
    xs = model.x0
    g_top = np.flatnonzero(np.abs(xs[:, 2] - (3.5 * dx)) < 1e-9)
    g_bot = np.flatnonzero(np.abs(xs[:, 2] - (H - 3.5 * dx)) < 1e-9)
    mid = np.flatnonzero((xs[:, 2] > 4 * dx) & (xs[:, 2] < H - 4 * dx))
    l0 = float(xs[g_bot, 2].mean() - xs[g_top, 2].mean())
    eps, szz = [], []
    while st.t < T:
        step(model, st)
        if st.step % 20 == 0:
            ell = float(st.x[g_bot, 2].mean() - st.x[g_top, 2].mean())
            eps.append(-math.log(ell / l0))  # compressive logarithmic strain, > 0
            szz.append(-float(st.sig[mid, 2, 2].mean()))  # compressive stress, > 0
    eps = np.array(eps)
    szz = np.array(szz)
    K = par.bulk_modulus
    M = par.p_wave_modulus
    sy = fy * (1 - NU_BONE) / (1 - 2 * NU_BONE)
    ey = sy / M
    el = (eps > 0.1 * ey) & (eps < 0.8 * ey)
    pl = eps > 1.5 * ey
    slope_el = np.polyfit(eps[el], szz[el], 1)[0]
    slope_pl = np.polyfit(eps[pl], szz[pl], 1)[0]
    # yield: intersection of the two fitted lines
    a1, b1 = np.polyfit(eps[el], szz[el], 1)
    a2, b2 = np.polyfit(eps[pl], szz[pl], 1)
    e_int = (b2 - b1) / (a1 - a2)
    s_yield = a1 * e_int + b1
    note = f"column 4x4x{nz}, dx {dx} mm, loaded over {T / t_transit:.0f} wave transits"
    return [check("uniaxial_strain_elastic_slope", slope_el, M, 0.03, "MPa, K + 4G/3; " + note),
            check("uniaxial_strain_yield_stress", s_yield, sy, 0.03, "MPa, f_y (1-nu)/(1-2nu)"),
            check("uniaxial_strain_plastic_slope", slope_pl, K, 0.05, "MPa, K")]
from bonesph.verification import contact_cases  # noqa: E402,F401  (registers)

"""The verification cases of ``bonesph verify`` (issue 3's list), each with its reference
equation. ``quick`` selects the resolution: quick runs all finish in a few minutes on a
2-core machine; the full ones refine.
"""

from __future__ import annotations

import math

import numpy as np

from bonesph.sph.model import Loading
from bonesph.sph.step import make_stepper
from bonesph.verification.result import CaseResult, check
from bonesph.verification.setups import (FrontArrivals, advance_and_read, case_settings, compress_between_platens,
                                         lattice, quasi_static_settings, single_material_model)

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
def kernel_case(quick: bool, device: str = "cpu") -> list[CaseResult]:
    """Partition of unity sum_j V_j W_ij = 1 in a lattice interior; with the correction the
    gradient of a linear field is exact; cell-list neighbours equal brute force."""
    from bonesph.sph.backends import cpu_loops as _cpu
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
        s = (w0 + nl.w[nl.rows[centre, 0]:nl.rows[centre, 1]].sum()) * dx**3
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
    _cpu.correction_matrices(xp, m, rho, nl.rows, nl.j, nl.fw, 1e-3, 0.0, C, active)
    A = np.array([[1.0, 2.0, 0.5], [0.3, -1.0, 2.0], [0.0, 0.4, 1.5]])
    L = np.empty((n, 3, 3))
    _cpu.velocity_gradient(xp, xp @ A.T, m, rho, nl.rows, nl.j, nl.fw, C, True, L)
    err = float(np.abs(L - A).max() / np.abs(A).max())
    # Corrected gradient of a linear field is exact: only round-off remains.
    out.append(check("kernel_linear_gradient_corrected", err, 0.0, 1e-10,
                     "max |L - A| / |A| on a perturbed lattice, all particles incl. surfaces", absolute=True))
    ref = neighbours_reference(xp, h)
    bad = sum(set(nl.row(i).tolist()) != ref[i] for i in range(n))
    out.append(check("neighbours_vs_kdtree", bad, 0, 0, "particles whose neighbour sets differ", absolute=True))
    return out


# --------------------------------------------------------------------------------------
# 2. P-wave speed in a laterally confined column
# --------------------------------------------------------------------------------------
def p_wave_case(quick: bool, device: str = "cpu") -> list[CaseResult]:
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
                                  settings=case_settings(kernel_correction=True, av_alpha=0.0,
                                                         artificial_stress_eps=0.0))
    stp = make_stepper(model, device=device)
    st = stp.state
    c = par.wave_speed
    stations = (3.0, 9.0)
    xs = model.x0
    sel = [np.flatnonzero((np.abs(xs[:, 2] - s) < dx / 2) & (np.abs(xs[:, 0] - 0.3) < 0.11)
                          & (np.abs(xs[:, 1] - 0.3) < 0.11)) for s in stations]
    front = FrontArrivals(len(stations), 0.5 * v0)  # where the front's mid-height passes
    while st.t < 11.0 / c and not front.complete:
        st = advance_and_read(stp)
        front.update(st.t, [float(st.v[s, 2].mean()) for s in sel])
    arrival = front.times
    measured = (stations[1] - stations[0]) / (arrival[1] - arrival[0])
    return [check("p_wave_speed", measured, c, 0.03, f"mm/s; column 6x6x{nz}, dx {dx} mm, corrected kernel")]


# --------------------------------------------------------------------------------------
# 3. uniaxial-strain compression, perfect plasticity
# --------------------------------------------------------------------------------------
def uniaxial_strain_case(quick: bool, device: str = "cpu") -> list[CaseResult]:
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
    stp = make_stepper(model, device=device)
    st = stp.state
    xs = model.x0
    g_top = np.flatnonzero(np.abs(xs[:, 2] - (3.5 * dx)) < 1e-9)
    g_bot = np.flatnonzero(np.abs(xs[:, 2] - (H - 3.5 * dx)) < 1e-9)
    mid = np.flatnonzero((xs[:, 2] > 4 * dx) & (xs[:, 2] < H - 4 * dx))
    l0 = float(xs[g_bot, 2].mean() - xs[g_top, 2].mean())
    eps, szz = [], []
    while st.t < T:
        st = advance_and_read(stp)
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


# --------------------------------------------------------------------------------------
# 7. oscillating plate (Gray, Monaghan & Swift 2001), free sides: beam form
# --------------------------------------------------------------------------------------
def _cantilever_mode(xi: np.ndarray, kL: float = 1.8751040687) -> np.ndarray:
    """First clamped-free mode shape f(x/L), f(0) = 0, normalised to f(1) = 1."""
    def f(s):
        k = kL * s
        a = (math.cos(kL) + math.cosh(kL)) / (math.sin(kL) + math.sinh(kL))
        return (np.cos(k) - np.cosh(k)) - a * (np.sin(k) - np.sinh(k))

    return f(xi) / f(1.0)


def plate_case(quick: bool, device: str = "cpu") -> list[CaseResult]:
    """Cantilever plate of GMS 2001 (L = 0.2 m, H = 0.02 m, rho = 1000 kg/m^3, E = 2 MPa,
    nu = 0.3975), cross-section H x b with free sides (b = H, or 3 particles in --quick),
    clamped by fixed particles at x < 0, started with its first-mode velocity profile.

    Reference (Euler-Bernoulli beam, free sides): omega^2 = E H^2 k^4 / (12 rho),
    kL = 1.8751; period 2 pi / omega. Energy: kinetic + internal stays at its initial
    value (no viscosity), drift over two periods under 5 % of it.
    """
    module, par = _elastic(E=2.0, nu=0.3975, rho=1e-9)
    L, H = 200.0, 20.0
    nh = 7 if quick else 8
    # the beam form does not depend on the width b (E I / (rho A) = E H^2 / (12 rho)): the
    # quick case is 3 particles wide (static-operator periods at 7 through H: +4.2 % at
    # width 3, +4.1 % at width 4), the full one square
    nw = 3 if quick else nh
    dx = H / nh
    nl = int(round(L / dx))
    n_clamp = 3
    x = lattice(nl + n_clamp, nw, nh, dx, origin=(-n_clamp * dx, 0.0, 0.0))
    fixed = np.flatnonzero(x[:, 0] < 0)
    # second-order correction: bending is a quadratic displacement field (settings.py).
    # First order, the solver's default, reads the outer layers' strain at 0.87 of exact:
    # period +17.4 % at nh = 5, +7.4 % at nh = 8 (docs/architecture.md)
    settings = case_settings(kernel_correction=True, correction_order=2, av_alpha=0.0, artificial_stress_eps=0.0)
    model = single_material_model(x, dx, module, par, settings=settings, loading=Loading(fixed=fixed))
    stp = make_stepper(model, device=device)
    st = stp.edit()  # the initial velocity is set below
    k = 1.8751040687 / L
    omega = math.sqrt(par.youngs_modulus_mpa * H**2 * k**4 / (12 * par.density_t_per_mm3))
    period = 2 * math.pi / omega
    v_tip = 1e-4 * par.wave_speed  # small amplitude: tip deflection ~ v_tip / omega ~ 1 mm
    xs = model.x0
    free = xs[:, 0] > 0
    st.v[free, 2] = v_tip * _cantilever_mode(xs[free, 0] / L)
    e0 = 0.5 * float(np.sum(model.mass * st.v[:, 2] ** 2))
    tip = np.flatnonzero(xs[:, 0] > L - dx)
    crossings = []
    prev = float(st.v[tip, 2].mean())
    t_prev = 0.0
    armed = True  # a crossing counts once |v| has reached half the amplitude since the last
    while st.t < 2.5 * period and len(crossings) < 5:
        st = advance_and_read(stp)
        vt = float(st.v[tip, 2].mean())
        armed = armed or abs(vt) > 0.5 * v_tip
        if armed and (prev > 0 >= vt or prev < 0 <= vt):
            # (a wobble of the higher modes about zero would otherwise count twice)
            crossings.append(t_prev + prev / (prev - vt) * (st.t - t_prev))
            armed = False
        prev, t_prev = vt, st.t
    # zero crossings of the tip velocity are half a period apart
    measured = 2 * float(np.mean(np.diff(crossings)))
    e = st.energy
    drift = (e["kinetic"] + e["internal"] - e["artificial_stress_work"] - e0) / e0
    note = (f"s; {nh} particles through H, {nw} across, dx {dx:g} mm, second-order correction (first order: +17 %), "
            f"{len(crossings)} zero crossings")
    return [check("plate_period", measured, period, 0.05, note),
            check("plate_energy_drift", drift, 0.0, 0.05, "relative to the initial kinetic energy", absolute=True)]


# --------------------------------------------------------------------------------------
# 4. the softened law: material point and compressed block
# --------------------------------------------------------------------------------------
def _uniaxial_stress_path(module, params, strains: np.ndarray) -> np.ndarray:
    """Drive one material point in uniaxial stress along z: the lateral strain rates are
    iterated (Newton with the elastic compliance) until sigma_xx = sigma_yy = 0."""
    p = module.pack(params)
    E, nu = params.youngs_modulus_mpa, params.poisson_ratio
    sig = np.zeros((1, 3, 3))
    state = np.zeros((1, module.N_STATE))
    W = np.zeros((1, 3, 3))
    diss = np.zeros(1)
    out = [0.0]
    dt = 1.0
    for de in np.diff(strains):
        lat = -nu * de
        for _ in range(50):
            s_try = sig.copy()
            st_try = state.copy()
            D = np.zeros((1, 3, 3))
            D[0, 0, 0] = D[0, 1, 1] = lat
            D[0, 2, 2] = de
            module.update_range(s_try, D, W, dt, st_try, p, np.array([0]), diss)
            r = 0.5 * (s_try[0, 0, 0] + s_try[0, 1, 1])
            if abs(r) < 1e-12 * max(1.0, abs(s_try[0, 2, 2])):
                break
            lat -= r * (1 - nu) / E  # lateral compliance of an elastic point in that state
        sig, state = s_try, st_try
        out.append(sig[0, 2, 2])
    return np.array(out)


def softened_case(quick: bool, device: str = "cpu") -> list[CaseResult]:
    """The study's softened von Mises law (E 300, f_y 5, eps_f 0.5, f_r 1 MPa).

    (a) A material point in uniaxial stress reproduces the input curve sigma(eps) at
    every tabulated point (exact up to the strain-increment split of the return map).
    (b) A block of particles compressed between frictionless platens reproduces E and
    f_y within 5 % (uniaxial stress, homogeneous).
    """
    from bonesph.sph.materials import softened_von_mises as svm

    par = svm.SoftenedVonMisesParams()
    out = []
    eps_tab, sig_tab = par.curve_points
    grid = np.unique(np.concatenate([np.linspace(0, 0.7, 141), eps_tab]))
    path = -_uniaxial_stress_path(svm, par, -grid)  # compression, magnitudes
    want = np.interp(grid, np.concatenate([[0.0], eps_tab]), np.concatenate([[0.0], sig_tab]))
    err = float(np.max(np.abs(path - want)) / par.yield_stress_mpa)
    out.append(check("softened_law_material_point", err, 0.0, 1e-6,
                     "max |sigma - sigma_table| / f_y along 0..0.7 strain, uniaxial stress", absolute=True))
    dx = 0.1
    nxy, nz = 6, (12 if quick else 20)
    eps, sig = compress_between_platens(svm, par, nxy=nxy, nz=nz, dx=dx, eps_end=0.04,
                                        transits=80 if quick else 200, settings=quasi_static_settings(),
                                        device=device)
    ey = par.yield_stress_mpa / par.youngs_modulus_mpa
    el = (eps > 0.2 * ey) & (eps < 0.7 * ey)
    E_meas = np.polyfit(eps[el], sig[el], 1)[0]
    fy_meas = float(sig.max())
    note = f"block {nxy}x{nxy}x{nz}, dx {dx} mm, frictionless platens, corrected kernel"
    out.append(check("softened_block_youngs_modulus", E_meas, par.youngs_modulus_mpa, 0.05, "MPa; " + note))
    out.append(check("softened_block_yield_stress", fy_meas, par.yield_stress_mpa, 0.05, "MPa, peak stress"))
    return out

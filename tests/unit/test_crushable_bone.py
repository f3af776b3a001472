"""Crushable bone (sph.materials.crushable_bone): the compiled law against an independent
NumPy / SciPy return, the solid particle as the softened von Mises law bit for bit, the
yield surface's closed form (uniaxial and hydrostatic), the compaction path against the
densification law, its dissipation, and the model / case wiring."""

from __future__ import annotations

import math

import numpy as np
import pytest

from bonesph.errors import InputError
from bonesph.sph.materials import crushable_bone as cb
from bonesph.sph.materials import softened_von_mises as svm

FITTED = dict(youngs_modulus_mpa=2340.0, yield_stress_mpa=39.0, fracture_strain=0.5, residual_stress_mpa=3.9)


def _random(n: int, seed: int = 0):
    rng = np.random.default_rng(seed)
    sig = rng.normal(0.0, 20.0, (n, 3, 3))
    sig = 0.5 * (sig + sig.transpose(0, 2, 1))
    D = rng.normal(0.0, 2e3, (n, 3, 3))
    W = rng.normal(0.0, 1e3, (n, 3, 3))
    st = np.zeros((n, cb.N_STATE))
    st[:, 0] = rng.uniform(0.0, 0.6, n)  # on the softening branch and past it
    st[:, 1] = rng.uniform(-0.8, 0.05, n)  # compacted, some fully, some dilated
    st[:, 2] = np.log(rng.uniform(0.15, 1.0, n))
    return sig, D, W, st


def _point_all(sig, D, W, dt, st, p):
    pt = cb.compiled_point()
    sig, st = sig.copy(), st.copy()
    diss = np.array([pt(sig[i], D[i], W[i], dt, st[i], p) for i in range(sig.shape[0])])
    return sig, st, diss


def test_the_compiled_return_equals_an_independent_one():
    """Both solve the same consistency condition, by different unknowns and root finders
    (kernel: t = dlambda / sigma_e in the g-divided stress, Illinois; reference: dlambda in
    the actual stress, Brent with an inner fixed point): to the solvers' tolerance, 1e-13
    of sigma_e, so 1e-10 relative leaves room for the conditioning of the strongly
    compacted particles (g up to 30)."""
    par = cb.CrushableBoneParams(**FITTED, densification_exponent=1.8)
    sig, D, W, st = _random(300)
    s1, st1, d1 = _point_all(sig, D, W, 1e-5, st, cb.pack(par))
    s2, st2, d2 = cb.stress_update_reference(sig, D, W, 1e-5, st, par)
    assert (st1[:, 0] > st[:, 0]).sum() > 250  # the returns are exercised
    assert (st1[:, 1] != st[:, 1]).sum() > 150  # and the crush
    assert np.abs(s1 - s2).max() < 1e-10 * np.abs(s2).max()
    assert np.abs(st1 - st2).max() < 1e-10
    assert np.abs(d1 - d2).max() < 1e-10 * np.abs(d2).max()
    assert (d1 >= 0.0).all()  # the second law: sigma : deps_p = sigma_e dlambda >= 0


def test_a_solid_particle_is_the_softened_von_mises_law_bit_for_bit():
    par = cb.CrushableBoneParams(**FITTED, densification_exponent=2.0)
    sig, D, W, st = _random(100, seed=1)
    st[:, 1:] = 0.0  # phi_0 = 1
    s1, st1, d1 = _point_all(sig, D, W, 1e-5, st, cb.pack(par))
    pt = svm.compiled_point()
    s2, k2 = sig.copy(), st[:, :1].copy()
    d2 = np.array([pt(s2[i], D[i], W[i], 1e-5, k2[i], svm.pack(par)) for i in range(100)])
    assert np.array_equal(s1, s2) and np.array_equal(st1[:, 0], k2[:, 0]) and np.array_equal(d1, d2)
    assert np.array_equal(st1[:, 1:], st[:, 1:])  # no volume strain, no densification


def _probe(sig: np.ndarray, phi0: float, par) -> float:
    """The plastic strain one zero-rate step gives the stress ``sig`` (0: inside)."""
    st = np.array([0.0, 0.0, math.log(phi0)])
    s = sig.copy()
    cb.compiled_point()(s, np.zeros((3, 3)), np.zeros((3, 3)), 1e-6, st, cb.pack(par))
    return float(st[0])


@pytest.mark.parametrize("phi0", [0.2, 0.5, 0.9])
def test_the_yield_surface_is_the_normalised_ellipse(phi0):
    """sigma_e = sqrt((q^2 + alpha^2 p^2) / (1 + alpha^2 / 9)) = f_y with
    alpha^2 = alpha_0^2 (1 - phi_0): uniaxial compression yields at f_y whatever the
    porosity (the study's curve keeps its meaning), hydrostatic compression at
    |p| = f_y sqrt(1 + alpha^2 / 9) / alpha; 1e-3 either side of the closed form."""
    par = cb.CrushableBoneParams(**FITTED, densification_exponent=2.0)
    fy = par.yield_stress_mpa
    a2 = par.alpha0_squared * (1.0 - phi0)
    uni = np.zeros((3, 3))
    uni[2, 2] = -1.0
    p_c = fy * math.sqrt(1.0 + a2 / 9.0) / math.sqrt(a2)
    for unit, level in ((uni, fy), (-np.eye(3), p_c)):
        assert _probe(0.999 * level * unit, phi0, par) == 0.0
        assert _probe(1.001 * level * unit, phi0, par) > 0.0
    # a porous particle (alpha^2 > 9 / 8) crushes under a pressure below its uniaxial strength
    assert (p_c < fy) == (a2 > 9.0 / 8.0)


def test_hydrostatic_compaction_follows_the_densification_law_to_full_density():
    """Perfectly plastic tissue (sigma_u = f_y) compressed hydrostatically: on the
    surface at every step, |p| = g f_y sqrt(b) / alpha with g = (phi / phi_0)^n,
    phi = phi_0 exp(-e_v), alpha^2 = alpha_0^2 (1 - phi), b = 1 + alpha^2 / 9; g and
    alpha are taken at the step's start (module docstring), so |p| lags the surface by
    the change of g sqrt(b) / alpha over one step (4e-4 at phi 0.3, growing as alpha
    vanishes at full density). The
    dissipation of each step is p de_v (no deviator; both negative)."""
    par = cb.CrushableBoneParams.perfectly_plastic(yield_stress_mpa=5.0, youngs_modulus_mpa=300.0)
    par = cb.CrushableBoneParams(**{**par.__dict__, "densification_exponent": 2.0})
    phi0, n_d, fy = 0.3, 2.0, 5.0
    p = cb.pack(par)
    pt = cb.compiled_point()
    sig = np.zeros((3, 3))
    st = np.array([0.0, 0.0, math.log(phi0)])
    dt = 1e-3
    D = -np.eye(3) * (2e-4 / 3.0) / dt  # tr(D) dt = -2e-4 a step
    W = np.zeros((3, 3))
    worst = 0.0
    steps_plastic = 0
    for _ in range(8000):
        ev0 = st[1]
        d = pt(sig, D, W, dt, st, p)
        pm = np.trace(sig) / 3.0
        if st[1] < ev0 and st[1] > math.log(phi0) + 1e-9:  # crushing, not yet dense
            phi = phi0 * math.exp(-st[1])
            a2 = par.alpha0_squared * (1.0 - phi)
            want = (phi / phi0) ** n_d * fy * math.sqrt(1.0 + a2 / 9.0) / math.sqrt(a2)
            # the lag of g sqrt(b) / alpha over the step: |de_v| (n + phi / (2 (1 - phi)))
            # to first order (d ln g / de_v = -n, d ln(1 / alpha) / de_v = phi / (2 (1 - phi)),
            # b's share below 1e-5); 10 % over it for the second-order terms
            lag = abs(st[1] - ev0) * (n_d + 0.5 * phi / (1.0 - phi))
            worst = max(worst, abs(-pm / want - 1.0) / lag)
            assert d == pytest.approx(pm * (st[1] - ev0), rel=1e-12)  # p de_v, both < 0
            steps_plastic += 1
    assert steps_plastic > 1000
    assert worst < 1.1, worst  # measured 0.98
    # alpha vanishes as the pores close, so the crush pressure grows without bound: the
    # particle approaches full bone and never passes it
    phi = phi0 * math.exp(-st[1])
    assert 0.99 < phi <= 1.0
    # unloading is elastic with the densified bulk modulus g K, g = (phi / phi_0)^n
    p0 = np.trace(sig) / 3.0
    ev = st[1]
    pt(sig, -D, W, dt, st, p)
    assert st[1] == ev
    assert (np.trace(sig) / 3.0 - p0) == pytest.approx((phi / phi0) ** n_d * par.bulk_modulus * 2e-4, rel=1e-12)


def test_parameters_and_case_keys_are_checked():
    with pytest.raises(InputError, match="plastic_poisson_ratio"):
        cb.CrushableBoneParams(plastic_poisson_ratio=0.5)
    with pytest.raises(InputError, match="densification_exponent"):
        cb.CrushableBoneParams(densification_exponent=-1.0)
    from bonesph.experiment.case import BoneSection

    with pytest.raises(ValueError, match="crushable_bone"):
        BoneSection(model="softened_von_mises", plastic_poisson_ratio=0.1)
    assert BoneSection(model="crushable_bone", plastic_poisson_ratio=0.1).plastic_poisson_ratio == 0.1


def test_the_model_starts_the_state_from_the_bone_fractions_and_steps_for_the_densest_state():
    """rest_state writes ln phi_0; the stable step takes the wave speed of a particle
    crushed to full density, c sqrt(s g_max) = c sqrt(phi_0^k phi_0^-n) (here n = 2 k:
    sqrt(phi_0^-k) above the solid's)."""
    from bonesph.sph.model import build_model
    from bonesph.sph.step import rest_state
    from bonesph.verification.setups import lattice, quasi_static_settings

    dx = 0.1
    x = lattice(4, 4, 4, dx)
    rng = np.random.default_rng(3)
    phi = rng.uniform(0.3, 1.0, x.shape[0])
    par = cb.CrushableBoneParams(**FITTED, densification_exponent=4.0)
    model = build_model(x, spacing_mm=dx, materials=[("bone", cb, par, np.arange(x.shape[0]))],
                        settings=quasi_static_settings(), stress_scale=phi**2, bone_fraction=phi)
    st = rest_state(model)
    assert np.allclose(np.exp(st.mat[:, 2]), model.bone_fraction, rtol=1e-14)
    assert model.c_max == pytest.approx(par.wave_speed * phi.min() ** -1.0, rel=1e-12)
    with pytest.raises(InputError, match="bone fraction"):
        build_model(x, spacing_mm=dx, materials=[("bone", cb, par, np.arange(x.shape[0]))],
                    settings=quasi_static_settings(), bone_fraction=np.zeros(x.shape[0]))


def test_a_crushing_block_closes_the_energy_ledger():
    """A porous block (phi_0 0.3-1, s = phi^2, n = 2) squeezed by a platen into a rigid
    cup (rollers on the sides and bottom): it yields and crushes; external work =
    internal + kinetic + dissipated to the leapfrog's booking error (< 1 %, as for the
    softened von Mises prism of test_nonlocal_softening)."""
    from bonesph.sph.model import Loading, build_model
    from bonesph.sph.solver import energy_balance
    from bonesph.sph.step import make_stepper
    from bonesph.verification.setups import lattice, quasi_static_settings

    dx = 0.1
    x = lattice(5, 5, 8, dx)
    rng = np.random.default_rng(4)
    phi = rng.uniform(0.3, 1.0, x.shape[0])
    par = cb.CrushableBoneParams(youngs_modulus_mpa=300.0, yield_stress_mpa=5.0, fracture_strain=0.05,
                                 residual_stress_mpa=1.0, densification_exponent=2.0)
    top = np.flatnonzero(x[:, 2] < dx)
    axes = np.zeros((x.shape[0], 3), bool)
    for a, n_a in ((0, 5), (1, 5)):
        axes[(x[:, a] < dx) | (x[:, a] > (n_a - 1) * dx), a] = True
    axes[x[:, 2] > 7 * dx, 2] = True
    held = np.flatnonzero(axes.any(axis=1) & (x[:, 2] >= dx))
    lo = Loading(prescribed=top, prescribed_velocity=np.array([0.0, 0.0, 0.004 * par.wave_speed]), roller=held,
                 roller_axes=axes[held])
    model = build_model(x, spacing_mm=dx, materials=[("bone", cb, par, np.arange(x.shape[0]))],
                        settings=quasi_static_settings(), loading=lo, stress_scale=phi**2, bone_fraction=phi)
    stp = make_stepper(model)
    for _ in range(900):
        stp.step()
    st = stp.state
    assert st.mat[:, 1].min() < -0.01  # crushed
    assert st.energy["plastic_dissipation"] > 0.1 * st.energy["external_work"]
    assert abs(energy_balance(st)["balance_error_rel"]) < 0.01


@pytest.mark.parametrize("rho", [0.5, 1.0, 1.3])
def test_the_default_densification_keeps_the_dense_particle_at_or_below_solid_bone(rho):
    """crush_setup's default n = min(1, rho) k: at full density the moduli are phi_0^(k - n)
    and the flow stresses phi_0^(rho k - n) of the solid tissue's (g = phi_0^-n on the
    partial-volume scales phi_0^k, phi_0^(rho k)); the larger of the two is exactly 1 (the
    dense particle is solid bone in the quantity that reaches it), neither passes 1."""
    from bonesph.experiment.bone_model import crush_setup
    from bonesph.experiment.case import parse_case

    k = 2.0
    case = parse_case({"specimen": {"bv_tv": 0.18, "tb_th_mm": 0.22, "tb_sp_mm": 0.54, "fill_rule": "partial",
                                    "partial_exponent": k, "partial_strength_ratio": rho},
                       "materials": {"bone": {"model": "crushable_bone"}}})
    phi0 = np.array([0.2, 0.5, 1.0])
    par, frac = crush_setup(case, cb, cb.CrushableBoneParams(**FITTED), phi0, np.ones(3, bool), phi0 ** (rho * k))
    assert par.densification_exponent == pytest.approx(min(1.0, rho) * k, rel=1e-15)
    assert np.array_equal(frac, phi0)
    g_max = cb.max_stiffening(par, frac)
    moduli, strength = phi0 ** k * g_max, phi0 ** (rho * k) * g_max
    assert np.all(moduli <= 1.0 + 1e-12) and np.all(strength <= 1.0 + 1e-12)
    assert np.allclose(np.maximum(moduli, strength), 1.0, rtol=1e-12)

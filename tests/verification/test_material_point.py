"""Material-point verification of the softened von Mises law against closed-form paths.

A material point has no spatial discretisation; the only approximations are the time
step of the stress update and the lateral-stress iteration. The radial return is exact
for proportional (radial) stress paths with piecewise-linear hardening, so paths (a) and
(b) must reproduce their references to round-off whatever the step, and the tolerances
below are set by the iteration tolerance, not by the step. Dissipation (c) is a
one-sided (end-of-step) rule, first order in the step, and its tolerance is the
step's rectangle-versus-trapezoid term.
"""

from __future__ import annotations

import numpy as np
import pytest

from bonesph.sph.materials import softened_von_mises as svm

E, NU, RHO = 300.0, 0.3, 1.9e-9
BONE = svm.SoftenedVonMisesParams()  # f_y 5 MPa, eps_f 0.5, f_r 1 MPa
MULTI = svm.SoftenedVonMisesParams.from_table(
    [5.0 / 300.0, 0.05, 0.1, 0.3, 0.35], [5.0, 8.0, 3.0, 2.0, 2.5],
    youngs_modulus_mpa=E, poisson_ratio=NU, density_t_per_mm3=RHO)
ZERO = np.zeros((3, 3))


def _drive_uniaxial_stress(params, strain_path, tol_mpa=1e-12):
    """Impose eps_zz along ``strain_path`` with sigma_xx = sigma_yy = 0 at every step.

    The lateral strain increments are iterated with the elastic lateral stiffness
    [[lambda + 2G, lambda], [lambda, lambda + 2G]] as the approximate Jacobian (a
    contraction, since the elastoplastic tangent is softer) until |sigma_xx|, |sigma_yy|
    <= tol_mpa. Returns sigma_zz, k, per-step dissipation, and the iteration counts.
    """
    point = svm.compiled_point()
    p = svm.pack(params)
    lam, g = params.lame_lambda, params.shear_modulus
    jac_inv = np.linalg.inv(np.array([[lam + 2 * g, lam], [lam, lam + 2 * g]]))
    sig, state, dt = np.zeros((3, 3)), np.zeros(1), 1.0
    szz, ks, diss, iters = [], [], [], []
    for de in np.diff(np.concatenate([[0.0], strain_path])):
        lateral = np.array([-NU * de, -NU * de])
        for it in range(200):
            s, st = sig.copy(), state.copy()
            d = point(s, np.diag([lateral[0], lateral[1], de]) / dt, ZERO, dt, st, p)
            resid = np.array([s[0, 0], s[1, 1]])
            if np.abs(resid).max() <= tol_mpa:
                break
            lateral -= jac_inv @ resid
        else:
            raise AssertionError(f"lateral stress iteration did not converge: {resid}")
        sig, state = s, st
        assert np.abs(sig - np.diag(np.diag(sig))).max() == 0.0  # no shear appears
        szz.append(sig[2, 2])
        ks.append(state[0])
        diss.append(d)
        iters.append(it)
    return np.array(szz), np.array(ks), np.array(diss), np.array(iters)


def _uniaxial_curve(params, strain):
    """The input curve: sigma = E eps to (eps_0, sigma_0), then the table, then constant."""
    eps_t, sig_t = params.curve_points
    mag = np.interp(np.abs(strain), np.concatenate([[0.0], eps_t]), np.concatenate([[0.0], sig_t]))
    return np.sign(strain) * mag


@pytest.mark.parametrize("params", [BONE, MULTI], ids=["default", "multi-segment"])
@pytest.mark.parametrize("sign", [1.0, -1.0], ids=["tension", "compression"])
def test_uniaxial_stress_reproduces_the_input_curve(params, sign):
    # Reference: uniaxial stress, monotonic loading. sigma_zz(eps) is the input curve
    # (linear elastic to the yield point, then the table, constant beyond), and the
    # accumulated plastic strain is k = |eps| - |sigma| / E. Von Mises is symmetric, so
    # compression gives the same curve with both signs flipped.
    eps_t, _ = params.curve_points
    path = np.union1d(np.linspace(0.0, 0.8, 161)[1:], eps_t)  # every table point, and between
    szz, k, diss, iters = _drive_uniaxial_stress(params, sign * path)
    expected = _uniaxial_curve(params, sign * path)
    assert np.all(np.abs(szz - expected) <= 1e-6 * np.abs(expected))
    on_table = np.isin(path, eps_t)
    assert on_table.sum() == eps_t.size
    assert np.allclose(k, np.maximum(path - np.abs(expected) / E, 0.0), rtol=1e-6, atol=1e-12)
    assert np.all(diss >= 0.0) and iters.max() < 100


@pytest.mark.parametrize("n_steps", [7, 50, 400])
def test_perfectly_plastic_uniaxial_strain_compression(n_steps):
    # Reference: uniaxial strain eps_zz = eps < 0, eps_xx = eps_yy = 0, Hooke then von
    # Mises with constant f_y. Elastic: sigma_zz = (K + 4G/3) eps, sigma_xx = lambda eps,
    # q = |sigma_zz - sigma_xx| = 2 G |eps|, so yield at |eps_Y| = f_y / (2 G), i.e.
    # |sigma_zz| = f_y (K + 4G/3) / (2G) = f_y (1 - nu) / (1 - 2 nu) = 8.75 MPa. Beyond,
    # the deviator stays on the surface and the mean stress follows K eps:
    # sigma_zz = K eps - 2 f_y / 3 (slope K), sigma_xx = K eps + f_y / 3.
    fy = 5.0
    params = svm.SoftenedVonMisesParams.perfectly_plastic(yield_stress_mpa=fy)
    kb, g, m = params.bulk_modulus, params.shear_modulus, params.p_wave_modulus
    eps_y = -fy / (2 * g)
    assert fy * m / (2 * g) == pytest.approx(fy * (1 - NU) / (1 - 2 * NU), rel=1e-14)
    path = np.union1d(np.linspace(-0.06, 0.0, n_steps + 1)[:-1], [eps_y])[::-1]
    point, p = svm.compiled_point(), svm.pack(params)
    sig, state, prev, dt = np.zeros((3, 3)), np.zeros(1), 0.0, 1e-3
    for eps in path:
        D = np.diag([0.0, 0.0, (eps - prev) / dt])
        point(sig, D, ZERO, dt, state, p)
        prev = eps
        if eps >= eps_y:
            zz, xx = m * eps, params.lame_lambda * eps
        else:
            zz, xx = kb * eps - 2 * fy / 3, kb * eps + fy / 3
        assert sig[2, 2] == pytest.approx(zz, rel=1e-6)
        assert sig[0, 0] == pytest.approx(xx, rel=1e-6) and sig[1, 1] == sig[0, 0]
        if eps == eps_y:
            assert abs(sig[2, 2]) == pytest.approx(fy * (1 - NU) / (1 - 2 * NU), rel=1e-9)
    # Plastic strain: the deviator of eps is (2/3) eps along zz and s_zz = -2 f_y / 3 stays
    # fixed, so eps_p,zz = (2/3)(eps - eps_Y), eps_p = eps_p,zz diag(-1/2, -1/2, 1) and
    # k = sqrt(2/3 eps_p : eps_p) = |eps_p,zz|.
    assert state[0] == pytest.approx(2.0 / 3.0 * abs(path[-1] - eps_y), rel=1e-6)


def _plastic_work_exact(params, k_end):
    """W = integral_0^k_end sigma_u(k) dk; exact by trapezoids on the table's breakpoints."""
    kt, st = params.hardening_table
    knots = np.union1d(kt[kt < k_end], [k_end])
    return np.trapezoid(params.flow_stress(knots), knots)


@pytest.mark.parametrize("params", [BONE, MULTI], ids=["default", "multi-segment"])
def test_dissipation_equals_integral_of_sigma_deps_p(params):
    # Reference: plastic dissipation = integral of sigma_zz d eps_p along the path, with
    # eps_p = eps_zz - sigma_zz / E measured from the recorded strain and stress, summed
    # by the trapezoid rule. The update returns sigma_{n+1} dk_n per step (end-of-step
    # stress), which differs from the trapezoid by 0.5 (sigma_{n+1} - sigma_n) deps_p per
    # step: the step's discretisation error, first order in the step. Both tend to the
    # closed-form plastic work integral_0^k sigma_u(k) dk.
    errors = []
    for n in (200, 400):
        path = np.linspace(0.0, 0.8, n + 1)[1:]
        szz, k, diss, _ = _drive_uniaxial_stress(params, path)
        sig = np.concatenate([[0.0], szz])
        eps_p = np.concatenate([[0.0], path - szz / E])
        d_sig, d_eps_p = np.diff(sig), np.diff(eps_p)
        trapezoid = np.sum(0.5 * (sig[1:] + sig[:-1]) * d_eps_p)
        step_error = np.sum(0.5 * np.abs(d_sig * d_eps_p))
        assert abs(diss.sum() - trapezoid) <= step_error * (1 + 1e-9) + 1e-12
        assert step_error < 0.02 * trapezoid
        exact = _plastic_work_exact(params, k[-1])
        errors.append(abs(diss.sum() - exact))
        assert errors[-1] <= 2 * step_error
    # First order: halving the step halves the error (ratio 2, within 20 %).
    assert 1.6 < errors[0] / errors[1] < 2.4

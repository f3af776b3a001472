"""Compiled SPH building blocks against their plain references."""

from __future__ import annotations

import numpy as np
import pytest

from bonesph.errors import InputError
from bonesph.sph.retarget import compiled


def _cloud(n_side=8, dx=0.1, seed=0):
    from bonesph.verification.setups import lattice

    rng = np.random.default_rng(seed)
    x = lattice(n_side, n_side, n_side, dx)
    return x + rng.uniform(-0.2, 0.2, x.shape) * dx, rng


def _random_fields(rng, n):
    """Masses, densities, velocities and symmetric stresses of n particles, all O(1)."""
    sig = rng.standard_normal((n, 3, 3))
    return (rng.uniform(0.9, 1.1, n), rng.uniform(0.9, 1.1, n), rng.standard_normal((n, 3)),
            sig + sig.transpose(0, 2, 1))


@pytest.mark.parametrize("kind", ["cubic", "wendland_c2"])
def test_compiled_kernels_match_numpy(kind):
    from bonesph.sph.backends import cpu_loops as _cpu
    from bonesph.sph.kernels import KERNEL_IDS, kernel_reference

    h = 0.12
    r = np.linspace(0, 2.5 * h, 97)
    w_ref, dw_ref = kernel_reference(kind, r, h)
    w = np.array([_cpu.dev.kernel_w(KERNEL_IDS[kind], ri, h) for ri in r])
    dw = np.array([_cpu.dev.kernel_dwdr(KERNEL_IDS[kind], ri, h) for ri in r])
    np.testing.assert_allclose(w, w_ref, rtol=1e-13, atol=1e-12 * w_ref.max())
    np.testing.assert_allclose(dw, dw_ref, rtol=1e-13, atol=1e-12 * np.abs(dw_ref).max())
    # dW/dr is the derivative of W (central differences, error O(dr^2))
    fd = np.gradient(w_ref, r)
    inner = (r > 0.05 * h) & (r < 1.9 * h) & (np.abs(r - h) > 0.05 * h)
    np.testing.assert_allclose(dw[inner], fd[inner], rtol=0.02, atol=1e-3 * np.abs(dw_ref).max())


def test_fused_gradient_equals_correction_then_gradient():
    from bonesph.sph.backends import cpu_loops as _cpu
    from bonesph.sph.neighbours import build_neighbours

    x, rng = _cloud()
    n = len(x)
    nl = build_neighbours(x, 0.12, 0)
    m = rng.uniform(0.9, 1.1, n) * 1e-3
    rho = rng.uniform(0.9, 1.1, n)
    v = rng.standard_normal((n, 3))
    C1, L1, a1 = np.empty((n, 3, 3)), np.empty((n, 3, 3)), np.empty(n)
    _cpu.correction_matrices(x, m, rho, nl.rows, nl.j, nl.fw, 1e-3, 0.2, C1, a1)
    _cpu.velocity_gradient(x, v, m, rho, nl.rows, nl.j, nl.fw, C1, True, L1)
    C2, L2, a2 = np.empty((n, 3, 3)), np.empty((n, 3, 3)), np.empty(n)
    _cpu.gradient(x, v, m, rho, nl.rows, nl.j, nl.fw, True, 1e-3, 0.2, C2, a2, L2)
    np.testing.assert_allclose(C2, C1, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(L2, L1, rtol=1e-10, atol=1e-10 * np.abs(L1).max())


@pytest.mark.parametrize("bad", [np.nan, np.inf])
def test_a_non_finite_position_stops_the_neighbour_search_naming_the_particle(bad):
    """A run gone unstable reaches the neighbour search with NaN or inf positions before
    check_state sees them; the cell grid sized from them would be an allocation of
    terabytes (a MemoryError that names nothing). It is a SolverError naming the particle."""
    from bonesph.errors import SolverError
    from bonesph.sph.neighbours import build_neighbours

    x, _ = _cloud()
    x[17, 1] = bad
    with pytest.raises(SolverError, match=r"particle 17 has a non-finite position .*1 particle\(s\) in all"):
        build_neighbours(x, 0.12, 0)


@pytest.mark.parametrize("recon", [0.0, 1.0])
@pytest.mark.parametrize("order", [1, 2])
def test_momentum_is_conserved_by_the_pair_forces(order, recon):
    # Each pair term is antisymmetric in (i, j) (first order: (B_i + B_j) . grad_i W_ij;
    # second order: sig_i g_ij / rho_i^2 - sig_j g_ji / rho_j^2), so sum_i m_i a_i = 0 to
    # round-off for any stress.
    from bonesph.sph.backends import cpu_loops as _cpu
    from bonesph.sph.neighbours import build_neighbours

    x, rng = _cloud()
    n = len(x)
    nl = build_neighbours(x, 0.12, 0)
    m, rho, v, sig = _random_fields(rng, n)
    L, act = np.empty((n, 3, 3)), np.empty(n)
    R = np.zeros((n, 3, 3))
    _cpu.artificial_stress(sig, rho, 0.3, R)
    acc, pav, pas = np.empty((n, 3)), np.empty(n), np.empty(n)
    if order == 1:
        C = np.empty((n, 3, 3))
        _cpu.gradient(x, v, m, rho, nl.rows, nl.j, nl.fw, True, 1e-3, 0.2, C, act, L)
        _cpu.forces(x, v, m, rho, np.ones(n), 0.12, sig, R, nl.rows, nl.j, nl.w, nl.fw, C, True, 1.0, 0.5, 4, 1.0,
                    acc, pav, pas, L=L, av_recon=recon)
    else:
        A3 = np.empty((n, 3, 9))
        _cpu.gradient2(x, v, m, rho, nl.rows, nl.j, nl.fw, 0.12, 1e-3, 0.2, 1e-3, A3, act, L)
        assert (act == 2).any()
        _cpu.forces2(x, v, m, rho, np.ones(n), 0.12, sig, R, nl.rows, nl.j, nl.w, nl.fw, A3, 1.0, 0.5, 4, 1.0,
                     acc, pav, pas, L=L, av_recon=recon)
    total = (m[:, None] * acc).sum(axis=0)
    scale = np.abs(m[:, None] * acc).sum()
    assert np.abs(total).max() < 1e-12 * scale
    assert pav.sum() >= 0  # viscosity only dissipates


def test_half_pair_forces_equal_full_rows():
    """The parallel force loop evaluates each pair once and applies it to both particles
    (forces_half_body, two-colour chunks at least the list's index band wide); the serial
    loop and the GPU sum full rows (forces_body). The bracket of pair_force is symmetric
    in i, j and grad_j W_ji = -grad_i W_ij exactly, so both give the same
    a_i = sum_j m_j t_ij and powers; only the order of summation differs: agreement to
    1e-12 of the largest term (float64 round-off over ~50 terms), with viscosity and
    artificial stress on, for 2 chunks up to the most the band allows, and the full-row
    parallel fallback. The half form conserves momentum to round-off, and its sums do not
    depend on the thread count (bitwise)."""
    import numba

    from bonesph.sph.backends import cpu_loops as _cpu
    from bonesph.sph.neighbours import build_neighbours

    x, rng = _cloud(n_side=17)
    n = len(x)
    assert n >= 4000  # the default SERIAL_BELOW: a model that takes the parallel path
    nl = build_neighbours(x, 0.12, 0)
    m, rho, v, sig = _random_fields(rng, n)
    R = np.zeros((n, 3, 3))
    _cpu.artificial_stress(sig, rho, 0.3, R)
    C, L, act = np.empty((n, 3, 3)), np.empty((n, 3, 3)), np.empty(n)
    _cpu.gradient.parallel(x, v, m, rho, nl.rows, nl.j, nl.fw, True, 1e-3, 0.2, C, act, L)
    C1, L1, act1 = np.empty((n, 3, 3)), np.empty((n, 3, 3)), np.empty(n)
    _cpu.gradient.serial(x, v, m, rho, nl.rows, nl.j, nl.fw, True, 1e-3, 0.2, C1, act1, L1)
    # the same per-particle body on each thread, compiled twice: the compilers may contract
    # different products into FMAs, so equal to round-off of the ~20-term sums, not bitwise
    np.testing.assert_allclose(L1, L, rtol=0, atol=1e-12 * np.abs(L).max())
    np.testing.assert_allclose(C1, C, rtol=0, atol=1e-12 * np.abs(C).max())
    np.testing.assert_array_equal(act1, act)
    band = int(_cpu.forward_band(nl.rows, nl.j))
    i_of = np.repeat(np.arange(n), nl.counts)
    assert band == int((nl.j - i_of).max())
    most = _cpu.forces.chunks(n, band)
    assert most >= 3

    # per-particle smoothing lengths (the viscosity reads h_ij = (h_i + h_j) / 2, symmetric,
    # so the half-pair loop's reuse of each pair for both particles still holds)
    hs = 0.12 * (1.0 + 0.2 * rng.random(n))

    def run(kind, nchunk=0, recon=0.0):
        acc, pav, pas, B = np.empty((n, 3)), np.empty(n), np.empty(n), np.empty((n, 3, 3))
        args = (x, v, m, rho, np.ones(n), hs, sig, R, nl.rows, nl.j, nl.w, nl.fw, C, True, 1.0, 0.5, 4, 1.0, acc,
                pav, pas, B, L, recon)
        if kind == "serial":
            _cpu.forces.serial(*args)
        elif kind == "full_parallel":
            _cpu.forces.full_parallel(*args)
        else:
            _cpu.forces.parallel(*args, np.full((n, 5), np.nan), nchunk)
        return acc, pav, pas

    for recon in (0.0, 1.0):  # Monaghan's viscosity, and the reconstructed one (symmetric in i, j too)
        ref = run("serial", recon=recon)
        for got in [run("full_parallel", recon=recon)] + [run("half", k, recon) for k in (2, 3, most)]:
            for k in range(3):
                np.testing.assert_allclose(got[k], ref[k], rtol=0, atol=1e-12 * np.abs(ref[k]).max())
            assert np.abs((m[:, None] * got[0]).sum(axis=0)).max() < 1e-12 * np.abs(m[:, None] * got[0]).sum()
    threads = numba.get_num_threads()
    try:
        numba.set_num_threads(1)
        one = run("half", most)
    finally:
        numba.set_num_threads(threads)
    for a, b in zip(one, run("half", most)):
        np.testing.assert_array_equal(a, b)


def test_second_order_gradient_is_exact_for_quadratic_fields():
    """gradient2_body fits gradient and Hessian by weighted least squares: for
    v = G x + 1/2 x.H.x it returns G + H x exactly (round-off, 1e-12 of the field's
    gradient) at every particle that kept second order, corners of a block included; the
    first-order correction is exact only for linear fields and is off by O(h |H|) at
    the surface. A particle without a quadratic fit equals first order to round-off."""
    from bonesph.sph.backends import cpu_loops as _cpu
    from bonesph.sph.neighbours import build_neighbours
    from bonesph.verification.setups import lattice

    rng = np.random.default_rng(0)
    x = lattice(7, 6, 5, 1.0) + rng.normal(scale=0.05, size=(210, 3))
    x = np.concatenate([x, [[3.5, 3.0, 7.0]]])  # a lone particle above the block: first order
    n, h = len(x), 1.2
    nl = build_neighbours(x, h, 0)
    m, rho = rng.uniform(0.9, 1.1, n), rng.uniform(0.9, 1.1, n)
    H = rng.normal(size=(3, 3, 3))
    H = H + H.transpose(0, 2, 1)
    G = rng.normal(size=(3, 3))
    v = x @ G.T + 0.5 * np.einsum("kab,na,nb->nk", H, x, x)
    exact = G[None] + np.einsum("kab,nb->nka", H, x)
    A3, act, L = np.empty((n, 3, 9)), np.empty(n), np.empty((n, 3, 3))
    _cpu.gradient2(x, v, m, rho, nl.rows, nl.j, nl.fw, h, 1e-3, 0.2, 1e-3, A3, act, L)
    C, act1, L1 = np.empty((n, 3, 3)), np.empty(n), np.empty((n, 3, 3))
    _cpu.gradient(x, v, m, rho, nl.rows, nl.j, nl.fw, True, 1e-3, 0.2, C, act1, L1)
    so = act == 2
    assert so[:210].all() and not so[210]
    assert np.abs(L[so] - exact[so]).max() < 1e-12 * np.abs(exact).max()
    assert np.abs(L1[:210] - exact[:210]).max() > 0.1  # first order misses the Hessian term at the surface
    np.testing.assert_allclose(L[~so], L1[~so], rtol=1e-12, atol=1e-12)


def test_sym_eig3_and_pinv():
    from bonesph.sph.backends import cpu_loops as _cpu

    f = compiled("cpu")
    rng = np.random.default_rng(1)
    for _ in range(20):
        A = rng.standard_normal((3, 3))
        A = A + A.T
        B, Q = A.copy(), np.empty((3, 3))
        f.sym_eig3(B, Q)
        np.testing.assert_allclose(Q @ np.diag(np.diag(B)) @ Q.T, A, atol=1e-12)
        np.testing.assert_allclose(np.sort(np.diag(B)), np.linalg.eigvalsh(A), atol=1e-12)
    A = rng.standard_normal((3, 3))
    A[2] = A[0] - 2 * A[1]  # rank 2
    out, S, Q = np.empty((3, 3)), np.empty((3, 3)), np.empty((3, 3))
    assert _cpu.dev.correction_inverse(A, 1e-3, 0.0, out, S, Q) == 0.0
    np.testing.assert_allclose(out, np.linalg.pinv(A), atol=1e-10)


def test_regularised_correction_inverse_matches_svd():
    """correction_inverse with s_min: C = V diag(sigma / max(sigma, s_min)^2) U^T for
    A = U diag(sigma) V^T (pinv3's docstring), so ||C||_2 <= 1 / s_min, exact 1 / sigma
    where every sigma >= s_min."""
    from bonesph.sph.backends import cpu_loops as _cpu

    rng = np.random.default_rng(3)
    out, S, Q = np.empty((3, 3)), np.empty((3, 3)), np.empty((3, 3))
    s_min = 0.2
    for sig in ([1.0, 0.7, 0.5], [1.0, 0.5, 0.05], [0.9, 0.01, 0.004], [1.0, 1.0, 0.0]):
        U, _ = np.linalg.qr(rng.standard_normal((3, 3)))
        V, _ = np.linalg.qr(rng.standard_normal((3, 3)))
        A = U @ np.diag(sig) @ V.T
        sig = np.asarray(sig)
        ref = V @ np.diag(sig / np.maximum(sig, s_min) ** 2) @ U.T
        full = _cpu.dev.correction_inverse(A.copy(), 1e-3, s_min, out, S, Q)
        assert full == (1.0 if sig.min() >= s_min else 0.0)
        np.testing.assert_allclose(out, ref, atol=1e-9)
        assert np.linalg.norm(out, 2) <= 1 / s_min + 1e-9


def test_regularised_inverse_equals_jacobi_pinv():
    """regularised_inverse (closed-form eigenvalues, no iteration) against the SVD
    formula V diag(sigma / max(sigma, s_min)^2) U^T and against pinv3 (Jacobi), on random
    matrices and on the hard ones: rank 1 and 2 (struts), S ~ I, and singular values
    clustered within 1e-9 and 1e-7 of s_min, across the kink of g(l) = 1/max(l, s_min^2).
    Tolerance 1e-12 relative: both are backward stable, so the error is a small multiple
    of eps ||S|| / s_min^2 (= 25 eps here, S ~ 1)."""
    f = compiled("cpu")
    rng = np.random.default_rng(0)
    s_min = 0.2
    out, out_j, S, Q = (np.empty((3, 3)) for _ in range(4))
    for k in range(600):
        U, _ = np.linalg.qr(rng.standard_normal((3, 3)))
        V, _ = np.linalg.qr(rng.standard_normal((3, 3)))
        sig = [rng.uniform(0, 1.2, 3), np.array([1.0, 0, 0]), np.array([1.0, 1, 0]),
               s_min * (1 + 1e-9 * rng.standard_normal(3)), 1 + 1e-12 * rng.standard_normal(3),
               np.r_[rng.uniform(0.5, 1), s_min * (1 + 1e-7 * rng.standard_normal(2))], np.zeros(3)][k % 7]
        A = U @ np.diag(sig) @ V.T
        ref = V @ np.diag(sig / np.maximum(sig, s_min) ** 2) @ U.T
        f.regularised_inverse(A, s_min * s_min, out, S)
        f.pinv3(A.copy(), 1e-14, out_j, S, Q, s_min)
        scale = max(np.abs(ref).max(), 1e-300)
        assert np.abs(out - ref).max() <= 1e-12 * scale + 1e-300, (k, sig)
        assert np.abs(out - out_j).max() <= 1e-12 * scale + 1e-300, (k, sig)


def test_settings_validation_and_unstable_step():
    from bonesph.sph.materials import elastic
    from bonesph.sph.settings import SolverSettings
    from bonesph.sph.solver import SolverError, stable_time_step
    from bonesph.sph.step import make_stepper
    from bonesph.verification.setups import lattice, single_material_model

    with pytest.raises(InputError, match="cfl"):
        SolverSettings(cfl=2.0)
    with pytest.raises(InputError, match="kernel"):
        SolverSettings(kernel="gauss")
    par = elastic.ElasticParams(youngs_modulus_mpa=300, poisson_ratio=0.3, density_t_per_mm3=1.9e-9)
    x = lattice(3, 3, 3, 0.1)
    model = single_material_model(x, 0.1, elastic, par, settings=SolverSettings())
    stepper = make_stepper(model)
    with pytest.raises(SolverError, match="above the stable limit"):
        stepper.step(dt=2 * stable_time_step(model, stepper.state))


def test_nan_and_escape_stop_the_run():
    from bonesph.sph.materials import elastic
    from bonesph.sph.settings import SolverSettings
    from bonesph.sph.solver import SolverError, check_state
    from bonesph.sph.step import initial_state
    from bonesph.verification.setups import lattice, single_material_model

    par = elastic.ElasticParams(youngs_modulus_mpa=300, poisson_ratio=0.3, density_t_per_mm3=1.9e-9)
    model = single_material_model(lattice(3, 3, 3, 0.1), 0.1, elastic, par, settings=SolverSettings())
    st = initial_state(model)
    st.v[4, 1] = np.nan
    with pytest.raises(SolverError, match="NaN in particle 4"):
        check_state(model, st)
    st = initial_state(model)
    st.x[2, 0] = 1e3
    with pytest.raises(SolverError, match="left the domain"):
        check_state(model, st)


def test_verlet_lists_give_the_same_pairs_as_a_fresh_search():
    from bonesph.sph.neighbours import VerletLists, build_neighbours

    x, rng = _cloud(seed=4)
    h = 0.12
    vl = VerletLists(h, 0, skin=0.15)
    for k in range(6):
        nl = vl.update(x)
        ref = build_neighbours(x, h, 0)
        for i in range(len(x)):
            a = nl.row(i)
            b = ref.row(i)
            assert set(a.tolist()) == set(b.tolist())
        # the Verlet rows keep gaps: compare the slots the rows hold
        held = nl.slots()
        np.testing.assert_array_equal(held, np.concatenate([np.arange(a, b) for a, b in nl.rows]))
        assert held.size == nl.pair_count == ref.pair_count
        np.testing.assert_allclose(np.sort(nl.w[held]), np.sort(ref.w), rtol=1e-13)
        np.testing.assert_allclose(np.sort(nl.fw[held]), np.sort(ref.fw), rtol=1e-13)
        x = x + rng.uniform(-1, 1, x.shape) * 0.004  # < half the skin (0.018 mm) per move
    assert vl.rebuilds < 6  # the candidates were reused at least once
    # candidate rows are sorted by j (the half-pair force loop's test j > i is predicted)
    c = vl.candidates
    assert all(np.all(np.diff(c.row(i)) > 0) for i in range(len(x)))
    # the pair arrays are reused step to step (fresh ones cost page faults every step)
    again = vl.update(x)
    assert np.shares_memory(again.j, nl.j) and np.shares_memory(again.fw, nl.fw)


@pytest.mark.parametrize("kind", ["cubic", "wendland_c2"])
def test_kernel_pair_fast_path_equals_kernel_functions(kind):
    from bonesph.sph import kernels
    f = compiled("cpu")
    kid = kernels.KERNEL_IDS[kind]
    h = 0.17
    for r in np.linspace(1e-3, 2.2 * h, 61):
        w, g = f.kernel_pair(kid, r, 1.0 / h)
        assert w == pytest.approx(f.kernel_w(kid, r, h), rel=1e-12, abs=1e-14)
        assert g == pytest.approx(f.kernel_dwdr(kid, r, h) / r, rel=1e-12, abs=1e-14)


def test_the_reconstructed_viscosity_spares_a_linear_velocity_field_and_damps_noise():
    """solver.av_reconstruct (pair_physics.reconstructed_approach): the viscosity acts on
    each pair's approach less the part the two particles' velocity gradients explain.
    For v = G x the corrected gradient is exact (L_i = G) wherever the correction is not
    regularised, so a_i = a_j = x_ij . G x_ij = v_ij . x_ij, phi = 1 and the reconstructed
    approach is 0 exactly: particles 2.5 h inside the block, all of whose neighbours have
    exact gradients, dissipate nothing (round-off of a 1e-2 power: < 1e-15), and the whole
    block less than 1e-3 of Monaghan's (the remainder at the edge and corner particles whose
    correction is regularised, s_min 0.2). Random particle noise has no linear part the two
    gradients agree on: at least 80 % of Monaghan's dissipation is kept (phi is small for
    most pairs). Monaghan's viscosity on the same linear field dissipates 0.22 mJ/s here."""
    from bonesph.sph.backends import cpu_loops as _cpu
    from bonesph.sph.neighbours import build_neighbours
    from bonesph.verification.setups import lattice

    rng = np.random.default_rng(1)
    dx = 0.1
    x = lattice(10, 10, 10, dx)
    x = x + rng.uniform(-0.2, 0.2, x.shape) * dx
    n, h = len(x), 1.2 * dx
    nl = build_neighbours(x, h, 0)
    m, rho = np.full(n, dx ** 3), np.ones(n)
    sig, R = np.zeros((n, 3, 3)), np.zeros((n, 3, 3))
    G = np.array([[-1.0, 0.3, 0.0], [0.1, -0.5, 0.2], [0.0, -0.2, -2.0]])

    def powers(v, recon):
        C, L, act = np.empty((n, 3, 3)), np.empty((n, 3, 3)), np.empty(n)
        _cpu.gradient(x, v, m, rho, nl.rows, nl.j, nl.fw, True, 1e-3, 0.2, C, act, L)
        acc, pav, pas = np.empty((n, 3)), np.empty(n), np.empty(n)
        _cpu.forces(x, v, m, rho, np.ones(n), h, sig, R, nl.rows, nl.j, nl.w, nl.fw, C, True, 1.0, 0.0, 0, 1.0,
                    acc, pav, pas, L=L, av_recon=recon)
        return pav

    linear = x @ G.T
    monaghan, recon = powers(linear, 0.0), powers(linear, 1.0)
    inner = np.all((x > x.min(0) + 2.5 * h) & (x < x.max(0) - 2.5 * h), axis=1)
    assert inner.sum() >= 27 and monaghan.sum() > 0.1
    assert np.abs(recon[inner]).max() < 1e-15
    assert 0 <= recon.sum() < 1e-3 * monaghan.sum()
    noise = 0.05 * rng.standard_normal((n, 3))
    kept = powers(noise, 1.0).sum() / powers(noise, 0.0).sum()
    assert 0.8 < kept <= 1.0 + 1e-12  # never more than Monaghan's

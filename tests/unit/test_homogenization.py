"""bonesph stiffness: the static operator is the solver's, and it is exact where it must be.

References:
- f = -K u: the explicit solver's momentum sum with sig = D : eps(u) (particle_loops),
  K = B^T diag(V D) B (homogenization/operator.py). Same floating-point sums in a
  different order, so they agree to round-off (1e-10 relative).
- A homogeneous, fully dense periodic cube: every particle has a full lattice
  neighbourhood, the affine field is in equilibrium and C_app = D (Hooke's law) to
  round-off.
- A prism of area fraction phi along z, mixed conditions: uniform uniaxial stress,
  E_z = phi E for the continuum; an upper bound for the discrete minimiser.
- Minimum potential energy: the KUBC uniaxial-strain field is admissible for the mixed
  problem, so E_mixed <= C_aa(KUBC) for every axis of any sample.
"""

from __future__ import annotations

import numpy as np
import pytest

from bonesph.errors import InputError
from bonesph.homogenization import apparent_stiffness, isotropic_stiffness, stiffness_matrix, strain_operator
from bonesph.sph.settings import SolverSettings


def _lattice(mask: np.ndarray, dx: float):
    ijk = np.argwhere(mask)[:, ::-1].astype(float)
    x = (ijk + 0.5) * dx
    box = ((0.0, 0.0, 0.0), tuple(float(s) * dx for s in mask.shape[::-1]))
    return x, np.full(x.shape[0], dx**3), box


def _porous(seed: int = 3, n: int = 10) -> np.ndarray:
    """A connected random open-cell structure: a cubic frame of rods plus random fill."""
    rng = np.random.default_rng(seed)
    m = rng.random((n, n, n)) < 0.35
    m[:, ::4, ::4] = True
    m[::4, :, ::4] = True
    m[::4, ::4, :] = True
    return m


@pytest.mark.parametrize("correction,order", [(True, 1), (False, 1), (True, 2)])
def test_static_operator_is_the_solvers_force(correction, order):
    from bonesph.sph.backends import cpu_loops as _cpu

    x, vol, _ = _lattice(_porous(), 0.1)
    x = x + np.random.default_rng(0).normal(scale=0.01, size=x.shape)  # not a perfect lattice
    settings = SolverSettings(kernel_correction=correction, correction_order=order)
    op = strain_operator(x, vol, 0.1, settings)
    D = isotropic_stiffness(1000.0, 0.3)
    K = stiffness_matrix(op, D)
    u = np.random.default_rng(1).normal(scale=1e-3, size=x.shape)

    # the solver's own routines: gradient of u, stress D : eps, momentum sums
    from bonesph.sph.kernels import KERNEL_IDS
    from bonesph.sph.neighbours import build_neighbours

    n = x.shape[0]
    h = settings.h_factor * 0.1
    nl = build_neighbours(x, h, KERNEL_IDS[settings.kernel])
    rho = np.full(n, 2.0)
    mass = rho * vol
    C = np.empty((n, 3, 3))
    active = np.empty(n)
    L = np.empty((n, 3, 3))
    if order == 2:
        C = np.empty((n, 3, 9))
        _cpu.gradient2(x, u, mass, rho, nl.rows, nl.j, nl.fw, h, settings.correction_det_min,
                       settings.correction_min_singular, settings.correction_min_pivot, C, active, L)
        assert (active == 2).mean() > 0.3  # the case must exercise the second-order branch
        assert (active < 2).any()  # ... and the first-order fallback
    else:
        _cpu.gradient(x, u, mass, rho, nl.rows, nl.j, nl.fw, correction, settings.correction_det_min,
                      settings.correction_min_singular, C, active, L)
    eps = 0.5 * (L + L.transpose(0, 2, 1))
    voigt = np.stack([eps[:, 0, 0], eps[:, 1, 1], eps[:, 2, 2], 2 * eps[:, 1, 2], 2 * eps[:, 0, 2],
                      2 * eps[:, 0, 1]], axis=1)
    np.testing.assert_allclose((op.B @ u.ravel()).reshape(n, 6), voigt, rtol=1e-10, atol=1e-12)
    s = voigt @ D.T
    sig = np.empty((n, 3, 3))
    for k, (a, b) in enumerate(((0, 0), (1, 1), (2, 2), (1, 2), (0, 2), (0, 1))):
        sig[:, a, b] = sig[:, b, a] = s[:, k]
    acc = np.empty((n, 3))
    zeros = np.zeros(n)
    if order == 2:
        _cpu.forces2(x, np.zeros_like(x), mass, rho, np.ones(n), h, sig, np.zeros((n, 3, 3)), nl.rows, nl.j,
                     nl.w, nl.fw, C, 0.0, 0.0, 0, 1.0, acc, zeros.copy(), zeros.copy())
    else:
        _cpu.forces(x, np.zeros_like(x), mass, rho, np.ones(n), h, sig, np.zeros((n, 3, 3)), nl.rows, nl.j, nl.w,
                    nl.fw, C, correction, 0.0, 0.0, 0, 1.0, acc, zeros.copy(), zeros.copy())
    f_solver = (mass[:, None] * acc).ravel()
    f_static = -(K @ u.ravel())
    np.testing.assert_allclose(f_static, f_solver, rtol=1e-9, atol=1e-9 * np.abs(f_solver).max())


@pytest.mark.parametrize("scaled", [False, True])
def test_matrix_free_operator_equals_the_assembled_stiffness(scaled):
    """The compiled products (homogenization/_kernels.py) against their SciPy references:
    B U by csr_matmat = B @ U; B^T diag(w D) B U = K @ U with K assembled by
    stiffness_matrix; diag(K) by stiffness_diagonal = K.diagonal(). Same sums in another
    order: round-off (1e-10 relative)."""
    from bonesph.homogenization._kernels import csr_matmat
    from bonesph.homogenization.operator import ElasticOperator

    x, vol, _ = _lattice(_porous(5), 0.1)
    x = x + np.random.default_rng(2).normal(scale=0.01, size=x.shape)
    op = strain_operator(x, vol, 0.1)
    D = isotropic_stiffness(1.0, 0.3)
    s = np.random.default_rng(3).uniform(0.4, 1.0, x.shape[0]) if scaled else None
    K = stiffness_matrix(op, D, s)
    eo = ElasticOperator.of(op, D, s)
    U = np.random.default_rng(4).normal(size=(3 * x.shape[0], 4))
    np.testing.assert_allclose(csr_matmat(op.B, U), op.B @ U, rtol=1e-12, atol=1e-12 * np.abs(op.B @ U).max())
    KU = K @ U
    np.testing.assert_allclose(eo.force(eo.strain(U)), KU, rtol=1e-10, atol=1e-10 * np.abs(KU).max())
    np.testing.assert_allclose(eo.diagonal(), K.diagonal(), rtol=1e-10)
    np.testing.assert_allclose(eo.energy(eo.strain(U)), U.T @ KU, rtol=1e-10)


@pytest.mark.slow  # 49 s; the KUBC dense cube below checks the same operator in the default run
def test_dense_cube_periodic_gives_hookes_law():
    x, vol, box = _lattice(np.ones((8, 8, 8), bool), 0.05)
    r = apparent_stiffness(x, vol, 0.05, box, bc="periodic", nu=0.3)
    np.testing.assert_allclose(r.C, isotropic_stiffness(1.0, 0.3), atol=1e-6)
    # E from the compliance: 1 / S_aa = E for an isotropic solid
    np.testing.assert_allclose(r.E_apparent, 1.0, rtol=1e-6)
    assert r.bv_tv == pytest.approx(1.0)


@pytest.mark.parametrize("order,lowest", [(1, 0.95), (2, 0.75)])
def test_dense_cube_kubc_is_bounded_by_hookes_law(order, lowest):
    """The affine field is KUBC-admissible and its strains are exact, so the discrete
    minimum energy is at most D's: C_aa <= D_aa. The nodal integration is not exact in
    the outer 2h of the cube (sum_j V_j (c_ij - c_ji) != 0 there), so the minimiser is
    softer; measured at 8^3 / 12^3 particles: first order 0.964 / 0.970 D_11 (shear
    0.967 / 0.968), second order 0.838 / 0.875 (shear 0.781 / 0.827; its wider fit breaks
    that balance more): asserted >= 0.95 and >= 0.75 (regression bands)."""
    x, vol, box = _lattice(np.ones((8, 8, 8), bool), 0.05)
    r = apparent_stiffness(x, vol, 0.05, box, bc="kubc", nu=0.3, rtol=1e-9,
                           settings=SolverSettings(correction_order=order))
    D = isotropic_stiffness(1.0, 0.3)
    assert np.all(np.diag(r.C) <= np.diag(D) * (1 + 1e-6))
    assert np.all(np.diag(r.C) >= lowest * np.diag(D))


def test_periodic_stiffness_does_not_depend_on_where_the_cell_is_cut():
    """A periodic medium: shifting the cell by whole particles describes the same
    material, so C must not change (to the CG tolerance)."""
    m = _porous(7, 10)
    x, vol, box = _lattice(m, 0.1)
    first_order = SolverSettings()  # with rtol 1e-4: what the tolerance below was set for
    a = apparent_stiffness(x, vol, 0.1, box, bc="periodic", rtol=1e-4, settings=first_order)
    x2, vol2, _ = _lattice(np.roll(m, (3, -2, 5), axis=(0, 1, 2)), 0.1)
    b = apparent_stiffness(x2, vol2, 0.1, box, bc="periodic", rtol=1e-4, settings=first_order)
    np.testing.assert_allclose(b.C, a.C, atol=2e-5 * np.abs(a.C).max())


def test_prism_mixed_gives_area_fraction():
    m = np.zeros((10, 8, 8), bool)  # z, y, x
    m[:, 2:6, 3:7] = True  # a 4 x 4 particle prism along z: phi = 16 / 64
    x, vol, box = _lattice(m, 0.1)
    r = apparent_stiffness(x, vol, 0.1, box, bc="mixed", rtol=1e-9, settings=SolverSettings())  # first order
    # uniaxial stress (u_z = eps z, u_x,y = -nu eps x,y) is admissible and its corrected
    # strains are exact, so E_z <= phi E; the nodal integration's boundary layer makes the
    # minimiser softer (the whole prism is within 2h of a surface): measured 0.969 phi E
    assert 0.95 * 16 / 64 <= r.E_apparent[2] <= 16 / 64 * (1 + 1e-6)
    # no load path across the prism: zero modulus, said in the notes
    assert r.E_apparent[0] == 0.0 and r.E_apparent[1] == 0.0
    assert any("normal to x" in note for note in r.notes)


@pytest.mark.slow  # 54 s cold (three operators compiled); the plates and the dense cube check each bound
def test_mixed_is_softer_than_kubc_uniaxial_strain():
    x, vol, box = _lattice(_porous(5, 12), 0.1)
    kubc = apparent_stiffness(x, vol, 0.1, box, bc="kubc", rtol=1e-9)
    periodic = apparent_stiffness(x, vol, 0.1, box, bc="periodic")
    np.testing.assert_allclose(periodic.C, periodic.C.T, atol=1e-12)
    mixed = apparent_stiffness(x, vol, 0.1, box, bc="mixed", rtol=1e-9)
    assert np.all(mixed.E_apparent <= np.diag(kubc.C)[:3] * (1 + 1e-6))
    assert np.all(mixed.E_apparent > 0)
    assert 0 < kubc.bv_tv < 1
    # symmetric and positive definite (an energy)
    np.testing.assert_allclose(kubc.C, kubc.C.T, atol=1e-12)
    assert np.linalg.eigvalsh(kubc.C).min() > 0


def test_bad_inputs_are_refused():
    x, vol, box = _lattice(np.ones((4, 4, 4), bool), 0.1)
    with pytest.raises(InputError, match="--bc"):
        apparent_stiffness(x, vol, 0.1, box, bc="affine")
    with pytest.raises(InputError, match="Poisson"):
        apparent_stiffness(x, vol, 0.1, box, bc="kubc", nu=0.5)
    with pytest.raises(InputError, match="only 1 particles"):
        apparent_stiffness(x[:1], vol[:1], 0.1, box)
    with pytest.raises(InputError, match="too small for periodic images"):
        apparent_stiffness(x, vol, 0.1, box, bc="periodic")


def _rod_lattice(n_vox: int = 36, period: int = 12, thick: int = 5) -> np.ndarray:
    """A cubic lattice of square rods along x, y and z (bool [z, y, x]); with rods 5 voxels
    thick every 12, the pooling by 4 splits each rod into partial groups."""
    i = np.arange(n_vox)
    on = (i % period) < thick
    z, y, x = np.meshgrid(on, on, on, indexing="ij")
    return (z & y) | (z & x) | (y & x)


def test_partial_volume_exponent_matches_the_reference_modulus():
    """objective_exponent finds the k at which the pooled model's E_z equals the 2-voxel
    reference model's to its 1 % tolerance (the secant on ln E(k), which falls with k as
    phi < 1), and a larger k gives a softer model."""
    from bonesph.homogenization.partial_volume import TOLERANCE, _e_z, objective_exponent

    mask = _rod_lattice()
    s = SolverSettings()
    fit = objective_exponent(mask, 0.035, group=4, fill_fraction=0.2, settings=s, reference_spacing_mm=0.07)
    assert fit.reference_group == 2 and fit.cube_voxels == 36 and not fit.clamped
    assert abs(np.log(fit.e_model / fit.e_reference)) < TOLERANCE
    assert 0.5 < fit.exponent < 4.0
    e_lo = _e_z(mask, 0.035, 4, 0.2, fit.exponent - 0.5, s)
    e_hi = _e_z(mask, 0.035, 4, 0.2, fit.exponent + 0.5, s)
    assert e_lo > fit.e_model > e_hi


def test_partial_volume_exponent_refuses_a_volume_too_small():
    from bonesph.homogenization.partial_volume import objective_exponent

    with pytest.raises(InputError, match="too small"):
        objective_exponent(np.ones((10, 10, 10), bool), 0.035, group=4, fill_fraction=0.2, settings=SolverSettings())


def test_auto_exponent_needs_the_one_measured_when_pooled():
    from bonesph.experiment.bone_model import exponent_of

    assert exponent_of({"partial_volume": {"exponent": 2.5}}) == 2.5
    with pytest.raises(InputError, match="partial_exponent"):
        exponent_of({"source": "old.h5"})


@pytest.mark.slow
def test_partial_volume_exponent_can_match_the_compressive_yield_stress():
    """quantity = 'yield': the secant on ln sigma_y(k) of compressions of the pooled cube
    (bonesph compress) reaches the reference cube's yield stress to 1 %, and the fit says
    it matched the yield."""
    from bonesph.experiment.case import parse_case
    from bonesph.experiment.compression import cube_yield_stress
    from bonesph.homogenization.partial_volume import TOLERANCE, objective_exponent

    case = parse_case({"specimen": {"specimen_row": 1}}, source="test")
    fit = objective_exponent(_rod_lattice(), 0.035, group=4, fill_fraction=0.2, settings=case.solver.settings(),
                             reference_spacing_mm=0.07, quantity="yield",
                             measure=lambda c, v, g, f, k: cube_yield_stress(c, v, g, f, k, case))
    assert fit.quantity == "yield" and not fit.clamped
    assert abs(np.log(fit.e_model / fit.e_reference)) < TOLERANCE


def test_a_clamped_exponent_fit_stops_the_build_naming_the_gap(monkeypatch):
    """An exponent at its bound is no match (measured: the yield match of the two-level-cut
    specimen 1 at 0.277 mm ended at k = 4 with the model 13.5x the reference): the build
    stops before a run on it, naming the quantity, the gap and the fix."""
    from types import SimpleNamespace

    from bonesph.experiment import assemble
    from bonesph.experiment.case import parse_case
    from bonesph.homogenization import partial_volume
    from bonesph.specimen.segmentation import Segmentation

    def clamped(*_a, **kw):
        return partial_volume.ExponentFit(exponent=4.0, e_reference=0.00255, e_model=0.0345, clamped=True,
                                          trials=[[1.0, 0.276], [2.0, 0.0916], [4.0, 0.0345]],
                                          quantity=kw.get("quantity", "modulus"))

    monkeypatch.setattr(partial_volume, "objective_exponent", clamped)
    case = parse_case({"specimen": {"specimen_row": 1, "fill_rule": "partial", "partial_exponent": "auto-yield"}},
                      source="test")
    volume = SimpleNamespace(spacing_mm=(0.035,) * 3, shape=(40, 40, 40), data=np.ones((40, 40, 40), np.uint8),
                             source="test")
    with pytest.raises(InputError, match=r"no exponent in \[0.5, 4\].*yield.*13.5 x the reference"):
        assemble._measured_exponent(case, SimpleNamespace(group=8, fill_fraction=0.2), volume,
                                    Segmentation(lo=1, hi=1, method="binary"))

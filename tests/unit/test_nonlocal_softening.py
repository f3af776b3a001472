"""Nonlocal softening (softened_von_mises, ``nonlocal_radius_mm``): the compiled average
against an independent k-d-tree implementation, its partition of unity and conservation,
the local law recovered below the particle spacing, and the limits it refuses."""

from __future__ import annotations

import numpy as np
import pytest

from bonesph.errors import InputError
from bonesph.sph.solver import energy_balance


def _jittered(n_side: int, dx: float, seed: int = 0):
    from bonesph.verification.setups import lattice

    rng = np.random.default_rng(seed)
    x = lattice(n_side, n_side, n_side, dx)
    return x + rng.uniform(-0.15, 0.15, x.shape) * dx, rng


def _average(x, kappa, vol, member, radius, h):
    """The solver's loop on the solver's neighbour rows (support 2h)."""
    from bonesph.sph.backends import cpu_loops
    from bonesph.sph.kernels import KERNEL_IDS
    from bonesph.sph.neighbours import build_neighbours

    nl = build_neighbours(x, h, KERNEL_IDS["cubic"])
    idx = np.flatnonzero(member).astype(np.int64)
    kbar = np.full(x.shape[0], np.nan)
    mat = kappa[:, None].copy()
    cpu_loops.nonlocal_average(idx, x, nl.rows, nl.j, member.astype(np.uint8), vol, mat, radius * radius, kbar)
    return kbar, idx


def test_the_compiled_nonlocal_strain_equals_an_independent_implementation():
    from bonesph.sph.materials.softened_von_mises import nonlocal_strain_reference

    dx = 0.1
    h = 1.2 * dx
    x, rng = _jittered(9, dx, seed=3)
    n = x.shape[0]
    kappa = rng.uniform(0.0, 1.0, n)
    vol = rng.uniform(0.5, 1.0, n) * dx**3
    member = x[:, 0] < 0.55  # two materials: only the first one's particles average
    radius = 1.8 * dx  # inside the rows' reach 2h = 2.4 dx
    kbar, idx = _average(x, kappa, vol, member, radius, h)
    want = nonlocal_strain_reference(x[idx], kappa[idx], vol[idx], radius)
    # the same sums in another order: round-off only
    assert np.allclose(kbar[idx], want, rtol=1e-12, atol=0.0)
    assert np.isnan(kbar[~member]).all()  # the other material's particles are not written


def test_the_average_is_a_partition_of_unity_and_conserves_the_strain_inside_a_lattice():
    from bonesph.verification.setups import lattice

    dx = 0.1
    h = 1.2 * dx
    x = lattice(12, 12, 12, dx)
    n = x.shape[0]
    vol = np.full(n, dx**3)
    member = np.ones(n, bool)
    radius = 2.0 * dx
    # Shepard normalisation: a uniform field is unchanged everywhere, boundaries included
    kbar, _ = _average(x, np.full(n, 0.37), vol, member, radius, h)
    assert np.allclose(kbar, 0.37, rtol=1e-14)
    # on a regular lattice the weights are symmetric, so a linear field is unchanged
    # wherever the whole ball of radius R is inside the block (sum_j a_ij (x_j - x_i) = 0)
    lin = 0.2 + 1.5 * x[:, 0] - 0.7 * x[:, 2]
    kbar, _ = _average(x, lin, vol, member, radius, h)
    inner = np.all((x > radius + 1e-9) & (x < 12 * dx - radius - 1e-9), axis=1)
    assert inner.sum() > 100
    assert np.allclose(kbar[inner], lin[inner], rtol=0.0, atol=1e-12)
    # a band one layer thick spreads over about R but keeps its integral: in the interior
    # every row's normalisation is the same, so sum_i V_i kbar_i = sum_j V_j k_j exactly
    band = np.where(np.abs(x[:, 2] - 0.65) < 1e-9, 1.0, 0.0) * inner
    kbar, _ = _average(x, band, vol, member, radius, h)
    assert np.isclose((vol * kbar).sum(), (vol * band).sum(), rtol=1e-12)
    spread = np.abs(x[kbar > 1e-12, 2] - 0.65).max()
    assert np.isclose(spread, 1.0 * dx)  # the layers within R (2 dx, exclusive) of the band: one each side


def _compress(radius: float, dx: float = 0.1, steps: int = 700):
    """A softening prism between platens (compress_between_platens' loading) for a few
    hundred steps past yield: its state."""
    from bonesph.sph.materials import softened_von_mises as svm
    from bonesph.sph.model import Loading
    from bonesph.sph.step import make_stepper
    from bonesph.verification.setups import lattice, quasi_static_settings, single_material_model

    par = svm.SoftenedVonMisesParams(youngs_modulus_mpa=300.0, yield_stress_mpa=5.0, fracture_strain=0.05,
                                     residual_stress_mpa=1.0, nonlocal_radius_mm=radius)
    x = lattice(4, 4, 10, dx)
    top = np.flatnonzero(x[:, 2] < dx)
    bottom = np.flatnonzero(x[:, 2] > 10 * dx - dx)
    lo = Loading(prescribed=top, prescribed_velocity=np.array([0.0, 0.0, 0.002 * par.wave_speed]), roller=bottom,
                 roller_axes=np.array([False, False, True]))
    model = single_material_model(x, dx, svm, par, loading=lo, settings=quasi_static_settings())
    stp = make_stepper(model)
    for _ in range(steps):
        stp.step()
    return stp.state


def test_a_radius_below_the_spacing_is_the_local_law_bit_for_bit():
    local = _compress(0.0)
    assert local.mat[:, 0].max() > 0.01  # the prism has yielded and softened
    below = _compress(0.06)  # no neighbour closer than R (the prism shortens by 4 %): kbar_i = k_i
    assert np.array_equal(local.mat, below.mat) and np.array_equal(local.sig, below.sig)
    spread = _compress(0.2)  # face and edge neighbours within R: the softening differs
    assert not np.array_equal(local.mat, spread.mat)
    # the plastic strain stays the particle's own (the state is not the average): a
    # particle that never reached yield keeps k = 0 even next to yielded ones
    assert spread.mat[:, 0].min() >= 0.0
    # the ledger closes as for the local law: the law's plastic work is booked from the
    # returned increment at the flow stress of kbar + dk; the platen's work is external
    # work (no indenter, so no penalty springs), to the leapfrog's booking error
    def error(st):
        return abs(energy_balance(st)["balance_error_rel"])

    assert error(local) < 0.01  # measured 0.1 %
    assert error(spread) < max(2.0 * error(local), 1e-3), (error(local), error(spread))


def test_a_radius_beyond_the_kernel_support_and_a_negative_one_are_refused():
    from bonesph.sph.materials import softened_von_mises as svm
    from bonesph.sph.settings import SolverSettings
    from bonesph.verification.setups import lattice, single_material_model

    with pytest.raises(InputError, match="nonlocal_radius_mm"):
        svm.SoftenedVonMisesParams(nonlocal_radius_mm=-0.1)
    par = svm.SoftenedVonMisesParams(nonlocal_radius_mm=0.3)
    with pytest.raises(InputError, match=r"2h = 0\.24"):
        single_material_model(lattice(3, 3, 3, 0.1), 0.1, svm, par, settings=SolverSettings())


def test_the_case_key_reaches_the_law_and_an_elastic_bone_refuses_it():
    from bonesph.experiment.case import BoneSection
    from bonesph.experiment.material_params import bone_params

    _, par = bone_params(BoneSection(nonlocal_radius_mm=0.25))
    assert par.nonlocal_radius_mm == 0.25
    _, par = bone_params(BoneSection(curve=[(5.0 / 300.0, 5.0), (0.5, 1.0)], nonlocal_radius_mm=0.2))
    assert par.nonlocal_radius_mm == 0.2
    with pytest.raises(ValueError, match="elastic bone does not soften"):
        BoneSection(model="elastic", nonlocal_radius_mm=0.2)

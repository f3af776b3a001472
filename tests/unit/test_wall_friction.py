"""A rigid wall with Coulomb friction (specimen.jacket = "wall", wall_friction = mu): the
kick of a particle on rollers against Coulomb's law, and a confined column whose walls take
load and whose friction closes the energy ledger."""

from __future__ import annotations

import numpy as np
import pytest

from bonesph.sph.solver import energy_balance


def _kick_one(v0, acc, mu, held=(1, 0, 0), dt=1e-3, m=2.0):
    """kick_body on one particle on rollers (the held components), as plain Python."""
    from bonesph.sph.particle_loops import kick_body

    v = np.array([v0], dtype=float)
    a = np.array([acc], dtype=float)
    e = np.zeros((6, 1))
    f_pres = np.zeros((1, 3))
    kick_body(0, v, a, dt, np.array([m]), np.zeros(1, np.int8), np.array([held], np.int8), np.zeros(1, np.int8),
              np.zeros((1, 3)), np.zeros((1, 3)), 0.0, 0.0, 0.0, 0.0, np.array([mu]), e, f_pres)
    return v[0], e[:, 0]


def test_a_particle_on_a_frictional_wall_slips_or_sticks_as_coulomb_says():
    dt, m = 1e-3, 2.0
    # pressed on the wall (x held) by m a_n = 2 x 50 N; free tangential velocity
    # v_t = v_old + dt a_t = (0, 3, 4) -> |v_t| = 5 mm/s; friction can take mu |a_n| dt
    v, e = _kick_one([0.0, 3.0 - 10.0 * dt, 4.0], [50.0, 10.0, 0.0], mu=0.4, dt=dt, m=m)
    dv = 0.4 * 50.0 * dt  # 0.02 mm/s: slip, v_t shrinks along itself
    assert np.allclose(v, [0.0, 3.0 * (1 - dv / 5.0), 4.0 * (1 - dv / 5.0)], rtol=1e-14)
    # the friction force m (v_free - v_new) / dt times the mean velocity, booked in row 5
    vo = np.array([0.0, 3.0 - 10.0 * dt, 4.0])
    f = m * (np.array([0.0, 3.0, 4.0]) - v) / dt
    assert np.isclose(e[5], f @ (0.5 * (vo + v)), rtol=1e-12) and e[5] > 0
    # Coulomb's bound: the friction force is mu times the normal reaction m |a_n|
    assert np.isclose(np.linalg.norm(f), 0.4 * m * 50.0, rtol=1e-12)
    # below the bound it sticks: |v_t| = 0.01 mm/s < mu |a_n| dt = 0.02 mm/s
    v, e = _kick_one([0.0, 0.01, 0.0], [50.0, 0.0, 0.0], mu=0.4, dt=dt, m=m)
    assert np.array_equal(v, [0.0, 0.0, 0.0])
    # mu = 0: the frictionless roller, bit for bit the kick without friction
    v, e = _kick_one([0.0, 3.0, 4.0], [50.0, 10.0, 0.0], mu=0.0, dt=dt, m=m)
    assert np.array_equal(v, [0.0, 3.0 + 10.0 * dt, 4.0]) and e[5] == 0.0


def _confined(mu: float, steps: int = 500):
    """An elastic-plastic column in a frictional channel: x faces on rollers with wall
    friction mu, pushed down by a platen; its state."""
    from bonesph.sph.materials import softened_von_mises as svm
    from bonesph.sph.model import Loading
    from bonesph.sph.step import make_stepper
    from bonesph.verification.setups import lattice, quasi_static_settings, single_material_model

    dx = 0.1
    par = svm.SoftenedVonMisesParams(youngs_modulus_mpa=300.0, yield_stress_mpa=5.0, fracture_strain=0.5,
                                     residual_stress_mpa=1.0)
    x = lattice(4, 3, 8, dx)
    top = np.flatnonzero(x[:, 2] < dx)
    bottom = np.flatnonzero(x[:, 2] > 8 * dx - dx)
    side = np.flatnonzero((x[:, 0] < dx) | (x[:, 0] > 3 * dx))
    side = np.setdiff1d(side, np.union1d(top, bottom))
    lo = Loading(prescribed=top, prescribed_velocity=np.array([0.0, 0.0, 0.003 * par.wave_speed]),
                 fixed=bottom, roller=side, roller_axes=np.array([True, False, False]), roller_friction=mu)
    model = single_material_model(x, dx, svm, par, loading=lo, settings=quasi_static_settings())
    stp = make_stepper(model)
    for _ in range(steps):
        stp.step()
    return stp.state


def test_wall_friction_adds_resistance_and_its_dissipation_closes_the_ledger():
    free = _confined(0.0)
    rough = _confined(0.5)
    # the walls take part of the platen's load: more force for the same travel
    assert rough.prescribed_force_n[2] > free.prescribed_force_n[2]
    e = rough.energy
    assert e["wall_friction_dissipation"] > 0 and free.energy["wall_friction_dissipation"] == 0.0
    # the platen's work = kinetic + internal + viscous + wall friction (no indenter, no
    # damping): solver.energy_balance closes to the leapfrog's booking error, as without
    # friction (no penalty energy: the platen's work is not the indenter's)
    def error(st):
        bal = energy_balance(st)
        assert bal["penalty_energy"] == 0.0
        return abs(bal["balance_error_rel"])

    assert error(rough) < max(2.0 * error(free), 1e-3), (error(free), error(rough))


def test_wall_friction_is_a_key_of_the_wall_jacket_only():
    from bonesph.experiment.case import SpecimenSection

    with pytest.raises(ValueError, match="wall_friction acts on the rigid wall"):
        SpecimenSection(source="synthetic", bv_tv=0.2, tb_th_mm=0.2, tb_sp_mm=0.5, jacket="bonded", wall_friction=0.3)
    with pytest.raises(ValueError, match="wall_friction = -0.1"):
        SpecimenSection(source="synthetic", bv_tv=0.2, tb_th_mm=0.2, tb_sp_mm=0.5, jacket="wall", wall_friction=-0.1)


def test_per_roller_friction_follows_its_particle_through_the_models_reordering():
    """build_model sorts the particles into cells; a coefficient given per roller must
    stay on its own particle (as the roller's axes do)."""
    from bonesph.sph.materials import elastic
    from bonesph.sph.model import Loading
    from bonesph.sph.settings import SolverSettings
    from bonesph.verification.setups import lattice, single_material_model

    x = lattice(6, 6, 6, 0.1)
    rng = np.random.default_rng(1)
    x = x[rng.permutation(x.shape[0])]  # an input order the model will change
    roller = np.flatnonzero((x[:, 0] < 0.1) | (x[:, 2] > 0.5))
    mu = np.where(x[roller, 0] < 0.1, 0.3, 0.0)  # the x = 0 face rough, the top's rollers smooth
    lo = Loading(roller=roller, roller_axes=np.array([True, False, True]), roller_friction=mu)
    par = elastic.ElasticParams(youngs_modulus_mpa=300, poisson_ratio=0.3, density_t_per_mm3=1.9e-9)
    model = single_material_model(x, 0.1, elastic, par, loading=lo, settings=SolverSettings())
    want = np.zeros(x.shape[0])
    want[roller] = mu
    assert np.array_equal(model.constraints.wall_mu, want[model.original_index])

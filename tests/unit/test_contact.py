"""Penalty contact with regularised Coulomb friction (bonesph.sph.contact)."""

from __future__ import annotations

import math
import types

import numpy as np
import pytest
from numba import cuda, float64

from bonesph.errors import InputError
from bonesph.sph.retarget import compiled
from bonesph.sph.contact import (
    CONTACT_OUT_SIZE,
    contact_forces,
    default_contact_radius,
    penalty_stiffness,
    regularisation_velocity,
)
from bonesph.sph.indenters import Indenter

K = 250.0  # N/mm
RC = 0.05  # mm
MU = 0.3
HALF = math.radians(27.5)


def _one(pos, vel, ind, offset=0.0, v_ind=(0.0, 0.0, 1.0), **kw):
    kw.setdefault("contact_radius_mm", RC)
    kw.setdefault("stiffness_n_per_mm", K)
    kw.setdefault("friction_coefficient", MU)
    kw.setdefault("v_reg", 1e-3)
    return contact_forces(
        np.atleast_2d(np.asarray(pos, float)), np.atleast_2d(np.asarray(vel, float)),
        ind, offset, np.asarray(v_ind, float), **kw,
    )


def test_pressed_particle_on_flat_face():
    # Reference: the law itself, f = k_n (-g) n with g = phi - r_c; the flat face's
    # outward normal is +z (towards the bone). Face at z = -1 moved by offset 1 -> z = 0.
    ind = Indenter.flat(tip_z=-1.0)
    depth = 0.03
    p = [0.3, 0.2, RC - depth]  # phi = RC - depth in front of the face
    res = _one(p, [0.0, 0.0, 0.0], ind, offset=1.0)
    assert res.n_contact == 1 and res.indices.tolist() == [0]
    np.testing.assert_allclose(res.forces[0], [0.0, 0.0, K * depth], rtol=1e-12, atol=1e-13)
    np.testing.assert_allclose(res.gaps, [-depth], rtol=1e-12)
    np.testing.assert_allclose(res.indenter_force, -res.forces[0], rtol=0, atol=0)
    assert res.axial_force_n == pytest.approx(K * depth, rel=1e-12)
    # moving straight along the normal: no tangential slip, no friction
    assert res.friction_dissipation == pytest.approx(0.0, abs=1e-20)
    # the particle approaches at 1 mm/s: the spring is being compressed
    assert res.normal_power == pytest.approx(-K * depth * 1.0, rel=1e-12)


def test_pressed_particle_on_cone_face():
    # Reference: cone face normal (cos a, 0, sin a) (a = half-angle); a particle at
    # distance r_c - depth outside the face along that normal has gap -depth.
    ind = Indenter.cone()
    nf = np.array([math.cos(HALF), 0.0, math.sin(HALF)])
    z0 = -2.0
    face = np.array([-z0 * math.tan(HALF), 0.0, z0])
    depth = 0.02
    res = _one(face + (RC - depth) * nf, [0, 0, 0], ind, v_ind=(0, 0, 0), v_reg=0.0)
    np.testing.assert_allclose(res.forces[0], K * depth * nf, rtol=1e-12, atol=1e-14)
    assert np.linalg.norm(res.forces[0]) == pytest.approx(K * depth, rel=1e-12)


def test_reaction_is_minus_sum_and_candidates_are_complete():
    # Reference: Newton's third law; and a brute-force sdf over every particle (no box
    # filtering) for which particles are in contact.
    ind = Indenter.cone(tip_z=-0.5)
    rng = np.random.default_rng(0)
    h = 0.1
    g = np.arange(-3.0, 3.0 + 1e-9, h)
    X, Y, Z = np.meshgrid(g, g, np.arange(0.05, 2.0, h), indexing="ij")
    pos = np.stack([X.ravel(), Y.ravel(), Z.ravel()], axis=1) + rng.normal(0, 0.01, (X.size, 3))
    vel = rng.normal(0, 1.0, pos.shape)
    res = _one(pos, vel, ind, offset=1.6, v_ind=(0, 0, 2.0))
    phi_all, _ = ind.sdf(pos, 1.6)
    touching = np.flatnonzero(phi_all - RC < 0)
    assert res.n_contact == touching.size > 100
    np.testing.assert_array_equal(np.sort(res.indices), touching)
    np.testing.assert_allclose(res.indenter_force, -res.forces.sum(axis=0), rtol=1e-13, atol=1e-10)
    untouched = np.setdiff1d(np.arange(pos.shape[0]), touching)
    assert not np.any(res.forces[untouched])
    assert res.axial_force_n > 0  # bone pushes back against the motion
    assert res.indenter_force.dtype == np.float64
    # float32 input gives the same answer to float32 precision of positions
    res32 = _one(pos.astype(np.float32), vel.astype(np.float32), ind, offset=1.6, v_ind=(0, 0, 2.0))
    assert res32.forces.dtype == np.float64
    assert abs(res32.n_contact - res.n_contact) <= 2


def test_sliding_particle_reaches_coulomb_limit():
    # Reference: Coulomb's law, |f_t| = mu |f_n| opposing the slip, for |v_t| > v_reg.
    ind = Indenter.flat()
    depth = 0.01
    v_ind = np.array([0.0, 0.0, 1.0])
    vel = v_ind + [0.6, -0.8, 0.25]  # slip (0.6, -0.8) = 1 mm/s >> v_reg, plus normal part
    res = _one([0.5, 0.5, RC - depth], vel, ind, v_ind=v_ind, v_reg=1e-3)
    f = res.forces[0]
    fn = K * depth
    assert f[2] == pytest.approx(fn, rel=1e-12)
    ft = f[:2]
    assert np.linalg.norm(ft) == pytest.approx(MU * fn, rel=1e-12)
    np.testing.assert_allclose(ft / np.linalg.norm(ft), [-0.6, 0.8], rtol=1e-12)
    assert res.friction_dissipation == pytest.approx(MU * fn * 1.0, rel=1e-12)
    assert res.normal_power == pytest.approx(fn * 0.25, rel=1e-12)


def test_slow_slip_below_v_reg_is_proportional():
    # Reference: the regularisation, f_t = -mu |f_n| v_t / v_reg for |v_t| < v_reg.
    ind = Indenter.flat()
    depth = 0.01
    v_reg = 1e-3
    forces = []
    for s in (0.1, 0.2, 0.5):
        vt = s * v_reg
        res = _one([0.5, 0.5, RC - depth], [vt, 0.0, 0.0], ind, v_ind=(0, 0, 0), v_reg=v_reg)
        forces.append(res.forces[0, 0])
        assert res.forces[0, 0] == pytest.approx(-MU * K * depth * s, rel=1e-12)
        assert abs(res.forces[0, 0]) < MU * K * depth
    assert forces[1] / forces[0] == pytest.approx(2.0, rel=1e-12)
    # default v_reg: 1e-3 of the indenter's speed (4 mm/s -> 4e-3 mm/s)
    assert regularisation_velocity([0, 0, 4.0]) == pytest.approx(4e-3)
    res = _one([0.5, 0.5, RC - depth], [2e-3, 0, 4.0], ind, v_ind=(0, 0, 4.0), v_reg=None)
    assert res.forces[0, 0] == pytest.approx(-MU * K * depth * 0.5, rel=1e-12)
    # a resting particle on a resting indenter with v_reg = 0: no friction, no NaN
    res = _one([0.5, 0.5, RC - depth], [0, 0, 0], ind, v_ind=(0, 0, 0), v_reg=0.0)
    assert np.all(np.isfinite(res.forces)) and res.forces[0, 0] == 0.0


def test_no_force_with_positive_gap():
    # Reference: the law, zero force for g >= 0.
    ind = Indenter.flat()
    pos = [[0.5, 0.5, RC + 1e-9], [0.5, 0.5, 3.0], [10.0, 0, 0], [2.5 + RC + 1e-6, 0.0, -1.0]]
    res = _one(pos, np.zeros((4, 3)), ind)
    assert res.n_contact == 0 and not np.any(res.forces)
    assert res.friction_dissipation == 0.0 and res.normal_power == 0.0
    np.testing.assert_array_equal(res.indenter_force, 0.0)


def test_dissipation_is_non_negative_and_matches_definition():
    # Reference: sum(-f_t . v_t) >= 0 since f_t is anti-parallel to v_t; computed here
    # independently from the returned forces.
    ind = Indenter.cone()
    rng = np.random.default_rng(1)
    pos = rng.uniform([-2.5, -2.5, -4.0], [2.5, 2.5, 0.1], size=(20000, 3))
    phi, _ = ind.sdf(pos)
    pos = pos[np.abs(phi) < 0.08]
    vel = rng.normal(0, 0.01, pos.shape)
    v_ind = np.array([0.0, 0.0, 0.02])
    res = _one(pos, vel, ind, v_ind=v_ind, v_reg=0.005)
    assert res.n_contact > 50
    assert res.friction_dissipation > 0
    _, n = ind.sdf(pos[res.indices])
    f = res.forces[res.indices]
    vrel = vel[res.indices] - v_ind
    vn = np.einsum("ij,ij->i", vrel, n)
    vt = vrel - vn[:, None] * n
    fn = np.einsum("ij,ij->i", f, n)
    ft = f - fn[:, None] * n
    per = -np.einsum("ij,ij->i", ft, vt)
    assert np.all(per >= -1e-15)
    assert res.friction_dissipation == pytest.approx(per.sum(), rel=1e-10)
    assert res.normal_power == pytest.approx(np.sum(fn * vn), rel=1e-10)
    assert np.all(np.linalg.norm(ft, axis=1) <= MU * fn * (1 + 1e-12))


def test_from_sdf_indenter_in_contact():
    # Reference: a sphere (exact SDF) pressed onto one particle: force along the radius.
    c = np.array([0.0, 0.0, -1.0])
    ind = Indenter.from_sdf(lambda p: np.linalg.norm(p - c, axis=1) - 1.0,
                            tip_z=0.0, radius_mm=1.0, name="ball", length_mm=2.0)
    d = np.array([0.0, 0.6, 0.8])
    res = _one(c + (1.0 + RC - 0.01) * d, [0, 0, 0], ind, v_ind=(0, 0, 0), v_reg=0.0)
    np.testing.assert_allclose(res.forces[0], K * 0.01 * d, rtol=1e-6)


def _contact_cases():
    th = math.radians(25.0)
    return [
        Indenter.flat(tip_z=-0.4, centre_xy=(0.2, -0.1)),
        Indenter.cone(tip_z=-0.3),
        Indenter.revolved(
            [(0.0, 0.0), (1.0, -0.5), (1.5, -0.5), (1.5, -4.0), (0.0, -4.0)],
            origin=(0.1, 0.0, -0.2), axis=(0.0, math.sin(th), math.cos(th)),
        ),
    ]


@pytest.mark.parametrize("case", range(3))
def test_compiled_contact_point_equals_numpy(case):
    # Reference: the vectorised NumPy contact_forces.
    ind = _contact_cases()[case]
    params = ind.pack()
    rng = np.random.default_rng(20 + case)
    pos = rng.uniform([-3, -3, -1.5], [3, 3, 0.8], size=(6000, 3))
    vel = rng.normal(0, 0.5, pos.shape)
    v_ind = ind.axis * 0.7
    offset = 0.35
    v_reg = 0.05
    res = _one(pos, vel, ind, offset=offset, v_ind=v_ind, v_reg=v_reg)
    out = np.zeros(CONTACT_OUT_SIZE)
    f = np.zeros_like(pos)
    n_in = 0
    diss = 0.0
    pw = 0.0
    for i in range(pos.shape[0]):
        flag = compiled("cpu").contact_force_point(
            pos[i, 0], pos[i, 1], pos[i, 2], vel[i, 0], vel[i, 1], vel[i, 2],
            v_ind[0], v_ind[1], v_ind[2], offset, 0.0, 0.0, params, RC, K, MU, v_reg, 0.0, out,
        )
        f[i] = out[:3]
        n_in += flag
        diss += out[7]
        pw += out[8]
        if flag:
            assert out[6] < 0
        else:
            assert out[6] >= 0 and not np.any(out[:3])
    assert n_in == res.n_contact > 20
    np.testing.assert_allclose(f, res.forces, rtol=0, atol=1e-10)
    assert diss == pytest.approx(res.friction_dissipation, rel=1e-10)
    assert pw == pytest.approx(res.normal_power, rel=1e-10)


def test_parameters_and_validation():
    # Reference: k_n = factor E h (a spacing^2 face on a spring one spacing long).
    assert penalty_stiffness(10000.0, 0.05) == pytest.approx(500.0)
    assert penalty_stiffness(10000.0, 0.05, factor=2.0) == pytest.approx(1000.0)
    assert default_contact_radius(0.05) == 0.025
    for bad in [(0.0, 0.05), (1e4, -1.0), (1e4, 0.05, 0.0)]:
        with pytest.raises(InputError):
            penalty_stiffness(*bad)
    ind = Indenter.flat()
    with pytest.raises(InputError):
        _one([0, 0, 0], [0, 0, 0], ind, friction_coefficient=-0.1)
    with pytest.raises(InputError):
        _one([0, 0, 0], [0, 0, 0], ind, stiffness_n_per_mm=0.0)
    with pytest.raises(InputError):
        _one([0, 0, 0], [0, 0, 0], ind, contact_radius_mm=-1.0)
    with pytest.raises(InputError):
        contact_forces(np.zeros((3, 2)), np.zeros((3, 2)), ind, 0.0, np.zeros(3),
                       contact_radius_mm=RC, stiffness_n_per_mm=K)


def _kernel_source(cfp):
    # module-level ``cuda`` and ``float64`` (globals, as Numba and its simulator expect)
    def kern(pos, vel, params, v_ind, offset, forces):
        i = cuda.grid(1)
        if i < pos.shape[0]:
            out = cuda.local.array(10, float64)
            cfp(pos[i, 0], pos[i, 1], pos[i, 2], vel[i, 0], vel[i, 1], vel[i, 2],
                v_ind[0], v_ind[1], v_ind[2], offset, 0.0, 0.0, params, 0.05, 250.0, 0.3, 0.05, 0.0, out)
            for k in range(3):
                forces[i, k] = out[k]

    return kern


def test_cuda_contact_kernel_compiles_to_ptx(monkeypatch):
    # Reference: the single source compiles for CUDA (PTX, sm_90) without a GPU. Numba
    # asks the (absent) device for its compute capability when a device function is
    # called from a kernel, so that query is stubbed; fresh dispatchers are built so
    # nothing compiled against the stub is left behind. Skipped without NVVM.
    import numba.cuda.dispatcher as cdisp

    if cuda.is_available():
        pytest.skip("a GPU is present: the gpu-marked test launches the kernel")
    if not hasattr(cdisp, "get_current_device"):
        pytest.skip("numba's CUDA dispatcher has changed")
    monkeypatch.setattr(cdisp, "get_current_device",
                        lambda: types.SimpleNamespace(compute_capability=(9, 0)))
    cfp = compiled("cuda").contact_force_point
    a2, a1 = float64[:, :], float64[:]
    try:
        ptx, _ = cuda.compile_ptx(_kernel_source(cfp), (a2, a2, a1, a1, float64, a2), cc=(9, 0))
    except Exception as exc:
        if "NVVM" in str(exc) or "nvvm" in str(exc) or "driver" in str(exc):
            pytest.skip(f"no CUDA toolkit: {exc}")
        raise
    assert ".target sm_90" in ptx and ".entry" in ptx


@pytest.mark.gpu
def test_cuda_contact_kernel_matches_numpy():
    # Reference: the NumPy contact_forces, on a real GPU (run with -m gpu).
    if not cuda.is_available():
        pytest.skip("no CUDA device")
    ind = Indenter.cone(tip_z=-0.3)
    rng = np.random.default_rng(5)
    pos = rng.uniform([-3, -3, -1.5], [3, 3, 0.8], size=(20000, 3))
    vel = rng.normal(0, 0.5, pos.shape)
    v_ind = np.array([0.0, 0.0, 0.7])
    kern = cuda.jit(_kernel_source(compiled("cuda").contact_force_point))
    forces = np.zeros_like(pos)
    kern[(pos.shape[0] + 127) // 128, 128](pos, vel, ind.pack(), v_ind, 0.35, forces)
    res = _one(pos, vel, ind, offset=0.35, v_ind=v_ind, v_reg=0.05)
    np.testing.assert_allclose(forces, res.forces, rtol=0, atol=1e-9)


def _random_contact(ind, angle, omega, seed=3):
    rng = np.random.default_rng(seed)
    pos = rng.uniform([-3, -3, -1.5], [3, 3, 0.8], size=(6000, 3))
    vel = rng.normal(0, 0.5, pos.shape)
    return pos, vel


@pytest.mark.parametrize("kind", ["cone", "mesh"])
def test_turning_indenter_compiled_equals_numpy_with_torque(kind):
    """A turned, turning indenter (angle, omega about its axis): the compiled point law and
    the NumPy contact_forces agree on every force, on the friction power and on the
    torque; for the mesh (not axisymmetric at its facets' scale: a 12-gon prism) the angle
    moves which particles touch."""
    import trimesh

    from bonesph.sph.indenters import mesh_indenter

    if kind == "cone":
        ind = Indenter.cone(tip_z=-0.3)
    else:
        prism = trimesh.creation.revolve(np.array([(0.0, -4.0), (2.0, -4.0), (2.0, 0.0), (0.0, 0.0)]), sections=12)
        ind = mesh_indenter(prism, spacing_mm=0.05, centre_xy=(0.2, -0.1), tip_z=-0.3)
    pos, vel = _random_contact(ind, 0.4, 2.0)
    v_ind = np.array([0.0, 0.0, 0.7])
    angle, omega, offset, v_reg = 0.4, 2.0, 0.35, 0.05
    res = contact_forces(pos, vel, ind, offset, v_ind, contact_radius_mm=RC, stiffness_n_per_mm=K,
                         friction_coefficient=MU, v_reg=v_reg, angle_rad=angle, omega_rad_s=omega)
    params = ind.pack()
    out = np.zeros(CONTACT_OUT_SIZE)
    f = np.zeros_like(pos)
    torque = diss = 0.0
    cfp = compiled("cpu").contact_force_point
    for i in range(pos.shape[0]):
        cfp(pos[i, 0], pos[i, 1], pos[i, 2], vel[i, 0], vel[i, 1], vel[i, 2], v_ind[0], v_ind[1], v_ind[2], offset,
            angle, omega, params, RC, K, MU, v_reg, 0.0, out)
        f[i] = out[:3]
        torque += out[9]
        diss += out[7]
    assert res.n_contact > 50
    np.testing.assert_allclose(f, res.forces, rtol=0, atol=1e-9)
    assert torque == pytest.approx(res.torque_nmm, rel=1e-9)
    assert diss == pytest.approx(res.friction_dissipation, rel=1e-9)
    if kind == "mesh":
        still = contact_forces(pos, vel, ind, offset, v_ind, contact_radius_mm=RC, stiffness_n_per_mm=K,
                               friction_coefficient=MU, v_reg=v_reg)
        assert not np.array_equal(still.indices, res.indices)


def _pressed_block(a=0.6, dx=0.15, depth=0.015):
    """A flat punch of radius a pressed ``depth`` into a 3 x 3 x 1.5 mm elastic block (E 300,
    nu 0.3, fixed bottom), held until it settles (damped near the fundamental mode)."""
    from bonesph.sph.model import Loading
    from bonesph.sph.step import make_stepper
    from bonesph.verification.setups import lattice, quasi_static_settings, single_material_model
    from bonesph.sph.materials import elastic

    par = elastic.ElasticParams(youngs_modulus_mpa=300.0, poisson_ratio=0.3, density_t_per_mm3=1.9e-9)
    n, nz = 20, 10
    x = lattice(n, n, nz, dx)
    H = nz * dx
    T = 25 * H / par.wave_speed
    punch = Indenter.flat(diameter_mm=2 * a, centre_xy=(1.5, 1.5), tip_z=0.0)
    lo = Loading(indenter=punch, indenter_speed_mm_s=depth / T, stop_offset_mm=depth, friction_coefficient=0.0,
                 contact_stiffness_n_per_mm=2 * 300.0 * dx, contact_radius_mm=0.5 * dx,
                 fixed=np.flatnonzero(x[:, 2] > H - dx))
    model = single_material_model(x, dx, elastic, par, loading=lo, settings=quasi_static_settings(
        damping_per_s=0.5 * math.pi * par.wave_speed / (2 * H)))
    stp = make_stepper(model)
    st = stp.state
    while st.indenter_offset_mm < depth or st.t < 1.3 * T:
        st = stp.step()
    return model, st


def test_spinning_punch_torque_frictionless_zero_and_coulomb_with_friction():
    """A flat punch (a = 1 mm) pressed 0.02 mm into an elastic block, then spun about its
    axis. Frictionless, the torque is zero to round-off (every normal of a body of
    revolution lies in a meridian plane). With mu = 0.3, once the whole face slides, the
    torque is mu sum |f_n| r over the contact particles (Coulomb at every particle;
    within 1 %, the slip of the few particles near the axis slower than v_reg being
    viscous), and mu F a times a factor between 2/3 (uniform pressure) and pi / 4 (the
    rigid punch's Boussinesq pressure, p ~ (1 - r^2/a^2)^-1/2), within the rim particles'
    share (particles within the contact radius of the rim push radially, adding torque
    but no axial force)."""
    from dataclasses import replace

    from bonesph.sph.step import Stepper

    a, mu = 0.6, 0.3
    model, st = _pressed_block(a=a)
    F = st.indenter_force_n
    assert F > 0
    for friction, expect_zero in ((0.0, True), (mu, False)):
        omega = 0.02 * model.c_max / a  # rim speed 2 % of the wave speed
        lo = replace(model.loading, indenter_speed_mm_s=0.0, angular_speed_rad_s=omega, friction_coefficient=friction,
                     stop_offset_mm=None)
        stp = Stepper(replace(model, loading=lo), st.copy())
        taus = []
        for k in range(160):
            s = stp.step()
            if k >= 80:
                taus.append(s.indenter_torque_nmm)
        tau = float(np.mean(taus))
        f = s.f_contact
        touching = np.flatnonzero(np.abs(f).sum(axis=1) > 0)
        if expect_zero:
            assert abs(tau) < 1e-12 * F * a
            continue
        # the torque on the punch opposes its spin: -mu sum |f_n| r with |f_n| the force
        # along the face's normal (the particle's force less its azimuthal part)
        r = np.hypot(s.x[touching, 0] - 1.5, s.x[touching, 1] - 1.5)
        e_phi = np.stack([-(s.x[touching, 1] - 1.5), s.x[touching, 0] - 1.5, 0 * r], axis=1) / r[:, None]
        f_t = np.einsum("ij,ij->i", f[touching], e_phi)
        f_n = np.linalg.norm(f[touching] - f_t[:, None] * e_phi, axis=1)
        assert s.indenter_torque_nmm == pytest.approx(-mu * np.sum(f_n * r), rel=0.01)
        ratio = -tau / (mu * s.indenter_force_n * a)
        assert 2.0 / 3.0 * 0.97 < ratio < math.pi / 4 * 1.1


def test_bone_block_balances_the_implant_force_and_torque_at_its_fixed_bottom():
    """Momentum balance of the bone block: the pair forces are applied to both particles
    of a pair (Newton's third law), so sum_i m_i a_i = sum_i f_contact,i - c sum_i m_i v_i
    (c the mass-proportional damping) to round-off, while the implant feels minus the
    contact sum. Pressed quasi-statically and spun with friction, the fixed bottom takes
    the load: the support's reaction (minus what the fixed particles' accelerations ask
    of it) balances the implant's axial force within the block's residual inertia
    (|sum over free particles of m a| / F, measured) and its torque about the axis within
    the damping of the block's twist (both measured: they fade within ~300 steps, and then
    the support's torque equals the implant's to 0.1 %, tested at 1 %). The angular
    balance sum r x m a = sum r x f_contact + r x f_damping holds to 1e-6 (measured 1e-9
    relative: the corrected pair forces are nearly central on this lattice)."""
    from dataclasses import replace

    from bonesph.sph.step import Stepper

    a, mu = 0.6, 0.3
    model, st = _pressed_block(a=a)
    omega = 0.02 * model.c_max / a
    lo = replace(model.loading, indenter_speed_mm_s=0.0, angular_speed_rad_s=omega, friction_coefficient=mu,
                 stop_offset_mm=None)
    m2 = replace(model, loading=lo)
    stp = Stepper(m2, st.copy())
    for _ in range(320):
        s = stp.step()
    m, c = m2.mass, m2.settings.damping_per_s
    ma = m[:, None] * s.acc
    f_c = s.f_contact
    # the exact identity (round-off of sums over 4,000 particles)
    lhs = ma.sum(axis=0)
    rhs = f_c.sum(axis=0) - c * (m[:, None] * s.v).sum(axis=0)
    assert np.allclose(lhs, rhs, rtol=0, atol=1e-9 * np.abs(f_c).sum())
    np.testing.assert_allclose(s.indenter_force_vector_n, -f_c.sum(axis=0), rtol=1e-12, atol=1e-15)
    fixed = lo.fixed
    free = np.setdiff1d(np.arange(m2.n), fixed)
    F = s.indenter_force_n
    support = -ma[fixed].sum(axis=0)  # the force the support applies to hold the fixed layer still
    residual = np.linalg.norm(ma[free].sum(axis=0))
    assert residual < 0.02 * F  # quasi-static: the free particles carry almost no net force
    # the support pushes up (-z) with the implant's force (+z into the block)
    assert -support[2] == pytest.approx(F, rel=0.02)
    r = s.x - np.array([1.5, 1.5, 0.0])
    tz = lambda f, idx: float(np.sum(r[idx, 0] * f[idx, 1] - r[idx, 1] * f[idx, 0]))
    every = np.arange(m2.n)
    damp = -c * m[:, None] * s.v
    assert tz(ma, every) == pytest.approx(tz(f_c, every) + tz(damp, every), rel=1e-6)
    t_support = -tz(ma, fixed)
    # the implant's torque is the bone's on it: the support holds the bone against minus that
    assert t_support == pytest.approx(s.indenter_torque_nmm, rel=0.01)

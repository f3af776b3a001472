"""Particles of different sizes in one model (multi-resolution: a coarse resin jacket).

A pair uses the mean smoothing length h_ij = (h_i + h_j) / 2: support 2 h_ij, kernel and
viscosity at h_ij. Checked here: the neighbour search against brute force, the Verlet
lists against a fresh search, equal and opposite pair forces (momentum), the corrected
gradient's exactness for linear fields across the interface, a compression wave through
a fine/coarse interface (front speed and transmitted amplitude), a static column's stress
on both sides of it, and the coarse resin jacket of an indentation case.
"""

from __future__ import annotations

import numpy as np
import pytest

from bonesph.sph.materials import elastic
from bonesph.sph.model import Loading, build_model
from bonesph.sph.settings import SolverSettings
from bonesph.verification.setups import FrontArrivals, lattice

E, NU, RHO = 300.0, 0.3, 1.8e-9


def _par():
    return elastic.ElasticParams(youngs_modulus_mpa=E, poisson_ratio=NU, density_t_per_mm3=RHO)


def _two_level_column(dx: float, n_fine: int, n_coarse: int, nxy: int = 6):
    """A square column: ``n_fine`` layers of spacing dx (z from 0), then ``n_coarse``
    layers of 2 dx, the same cross-section (nxy dx square). Returns (x, volumes,
    h_scale, z of the interface)."""
    xf = lattice(nxy, nxy, n_fine, dx)
    zi = n_fine * dx
    xc = lattice(nxy // 2, nxy // 2, n_coarse, 2 * dx, origin=(0.0, 0.0, zi))
    x = np.concatenate([xf, xc])
    vol = np.concatenate([np.full(len(xf), dx**3), np.full(len(xc), (2 * dx) ** 3)])
    hsc = np.concatenate([np.ones(len(xf)), np.full(len(xc), 2.0)])
    return x, vol, hsc, zi


def test_variable_h_neighbours_match_brute_force():
    """Every pair with r_ij < h_i + h_j and no other, W and F at h_ij (the k-d tree and
    the NumPy kernel as oracles)."""
    from scipy.spatial import cKDTree

    from bonesph.sph.kernels import kernel_reference
    from bonesph.sph.neighbours import build_neighbours

    rng = np.random.default_rng(3)
    x = rng.random((1500, 3)) * np.array([2.0, 1.0, 1.0])
    hs = np.where(x[:, 0] < 1.0, 0.08, 0.16) * (1.0 + 0.1 * rng.random(len(x)))
    nl = build_neighbours(x, 0.0, 0, hs=hs)
    tree = cKDTree(x)
    cand = tree.query_pairs(2.0 * hs.max(), output_type="ndarray")
    r = np.linalg.norm(x[cand[:, 0]] - x[cand[:, 1]], axis=1)
    inside = r < hs[cand[:, 0]] + hs[cand[:, 1]]
    want = {(int(a), int(b)) for a, b in cand[inside]} | {(int(b), int(a)) for a, b in cand[inside]}
    owner = np.repeat(np.arange(len(x)), nl.counts)
    got = set(zip(owner.tolist(), nl.j.tolist()))
    assert got == want
    hij = 0.5 * (hs[owner] + hs[nl.j])
    rr = np.linalg.norm(x[owner] - x[nl.j], axis=1)
    w_ref = np.array([kernel_reference("cubic", np.array([a]), b)[0][0] for a, b in zip(rr[:400], hij[:400])])
    f_ref = np.array([kernel_reference("cubic", np.array([a]), b)[1][0] / a for a, b in zip(rr[:400], hij[:400])])
    # the compiled kernel and the NumPy oracle are the same polynomial: round-off only
    np.testing.assert_allclose(nl.w[:400], w_ref, rtol=1e-12, atol=1e-12 * np.abs(w_ref).max())
    np.testing.assert_allclose(nl.fw[:400], f_ref, rtol=1e-12, atol=1e-12 * np.abs(f_ref).max())


def test_variable_h_verlet_lists_equal_a_fresh_search():
    """After moves below half the skin the Verlet lists hold the pairs (and factors) of
    a fresh search; after a larger move they rebuild and still do."""
    from bonesph.sph.neighbours import VerletLists, build_neighbours

    x, _, hsc, _ = _two_level_column(0.1, 8, 4)
    hs = 0.12 * hsc
    rng = np.random.default_rng(5)
    vl = VerletLists(0.12, 0, hs=hs)
    for step, amp in enumerate((0.0, 0.001, 0.001, 0.05)):  # half the skin: 0.018 mm
        x = x + amp * rng.standard_normal(x.shape)
        got = vl.update(x)
        ref = build_neighbours(x, 0.0, 0, hs=hs)
        for i in range(len(x)):
            a = got.j[got.rows[i, 0]:got.rows[i, 1]]
            b = ref.row(i)
            assert set(a.tolist()) == set(b.tolist()), (step, i)
            fa = dict(zip(a.tolist(), got.fw[got.rows[i, 0]:got.rows[i, 1]].tolist()))
            fb = dict(zip(b.tolist(), ref.fw[ref.rows[i, 0]:ref.rows[i, 1]].tolist()))
            for j in fa:
                assert fa[j] == pytest.approx(fb[j], rel=1e-12)
    assert vl.rebuilds == 2


def _model(x, dx, loading, settings=None, vol=None, hsc=None):
    """One elastic material over x (particles of spacing dx, or of their h_scale hsc)."""
    s = settings or SolverSettings(kernel_correction=True, av_alpha=1.0, artificial_stress_eps=0.0)
    return build_model(x, spacing_mm=dx, materials=[("solid", elastic, _par(), np.arange(len(x)))], settings=s,
                       loading=loading, volumes=vol, h_scale=hsc)


def _column_model(dx, n_fine, n_coarse, loading):
    x, vol, hsc, zi = _two_level_column(dx, n_fine, n_coarse)
    return _model(x, dx, loading, vol=vol, hsc=hsc), zi


def test_multi_resolution_conserves_momentum_and_energy():
    """Free column, a long-wave velocity field: the pair forces are equal and opposite
    (h_ij is symmetric), so total momentum stays at its start to round-off; and the
    ledger closes: kinetic + internal + viscous = the initial kinetic energy.

    Energy tolerance 1 %: the forces are the exact transpose of the gradient whatever the
    pair's h (the internal power is -sum V sigma : L identically), so what is left is the
    leapfrog's O((omega dt)^2) error. On one resolution this field closes to 3e-5; the
    interface scatters a few % of the energy into short waves near the stable step's
    frequency, whose error is some percent of their energy (measured 0.29 % overall)."""
    from bonesph.sph.step import make_stepper

    m, _ = _column_model(0.1, 8, 4, Loading())
    assert m.multi_resolution and m.h == pytest.approx(0.12)
    stp = make_stepper(m)
    st = stp.edit()
    st.v[:] = 50.0 * np.sin(np.pi * st.x[:, 2:3] / 1.6) * np.array([1.0, 0.3, 0.5])
    st.v[:] += 5.0 * np.random.default_rng(7).standard_normal(st.v.shape)
    p0 = (m.mass[:, None] * st.v).sum(axis=0)
    ke0 = 0.5 * float((m.mass * (st.v**2).sum(axis=1)).sum())
    for _ in range(200):
        stp.step()
    p1 = (m.mass[:, None] * st.v).sum(axis=0)
    scale = float((m.mass * np.linalg.norm(st.v, axis=1)).sum())
    # each step adds sum_i m_i dt a_i, zero up to the round-off of sums of ~50 terms per particle
    assert np.abs(p1 - p0).max() < 1e-11 * scale
    e = st.energy
    total = e["kinetic"] + e["internal"] + e["viscous_dissipation"]
    assert abs(total - ke0) < 0.01 * ke0
    assert e["viscous_dissipation"] > 0


def test_corrected_gradient_exact_for_linear_fields_across_the_interface():
    """The first-order corrected gradient reproduces a linear velocity field exactly
    (M_i^-T cancels the sum's first moment whatever the neighbours' sizes): L_i = G at
    every particle whose correction is a full inverse, fine, coarse and at the interface."""
    from bonesph.sph.step import make_stepper

    m, zi = _column_model(0.1, 8, 4, Loading())
    stp = make_stepper(m)
    st = stp.edit()
    G = np.array([[0.3, -0.2, 0.1], [0.05, 0.4, -0.3], [0.2, 0.1, -0.5]])
    st.v[:] = st.x @ G.T
    be = stp.backend
    pairs = be.neighbours(st)
    be.gradient(st, pairs)
    L = be._buf("L", (m.n, 3, 3), st.x.dtype)
    active = be._buf("active", (m.n,), st.x.dtype)
    full = active == 1.0
    near = np.abs(m.x0[:, 2] - zi) < 0.3  # both sides of the interface, within a coarse support
    assert full[near].sum() > 20
    # exact up to the round-off of the moment sums and the 3x3 inverse
    np.testing.assert_allclose(L[full], np.broadcast_to(G, L[full].shape), atol=1e-10)


def _driven_column(dx, n_fine, n_coarse, v0):
    """The p-wave setup of the verification suite on the two-level column: the first
    fine layer driven at v0 along +z, every particle on rollers (uniaxial strain)."""
    x, vol, hsc, zi = _two_level_column(dx, n_fine, n_coarse)
    drive = np.flatnonzero(x[:, 2] < dx)
    lo = Loading(prescribed=drive, prescribed_velocity=np.array([0.0, 0.0, v0]), roller=np.arange(len(x)),
                 roller_axes=np.array([True, True, False]))
    s = SolverSettings(kernel_correction=True, av_alpha=0.0, artificial_stress_eps=0.0)
    return _model(x, dx, lo, s, vol, hsc), zi


def test_compression_wave_crosses_the_interface_without_reflection():
    """A step compression wave (particle velocity v0) from the fine half into the coarse
    half of one material: the impedances are equal, so nothing is reflected and the
    coarse half carries v0 behind a front moving at c = sqrt((K + 4G/3) / rho).

    Tolerances: the front speed 3 % (the verification suite's p-wave case on one
    resolution). The transmitted particle velocity v_t = 2 Z1 / (Z1 + Z2) v0: within
    5 % of v0 means the coarse particles' effective impedance Z2 = rho c within 10 % of
    the fine's; the plateau is read as the mean over the coarse stations behind the front
    (the leapfrog's Gibbs ringing averages out over the window)."""
    from bonesph.sph.step import make_stepper

    dx, v0 = 0.1, 100.0
    m, zi = _driven_column(dx, 30, 30, v0)  # fine to 3 mm, coarse to 9 mm
    c = _par().wave_speed
    stp = make_stepper(m)
    st = stp.state
    xs = m.x0
    stations = (4.2, 7.8)  # both in the coarse half, a support and more from the interface
    sel = [np.flatnonzero(np.abs(xs[:, 2] - s) < dx + 1e-9) for s in stations]
    fine_sel = np.flatnonzero(np.abs(xs[:, 2] - 1.5) < dx / 2)
    front = FrontArrivals(len(stations), 0.5 * v0)  # the verification suite's p-wave reading
    arrival = front.times
    plateau, fine_after = [], []
    while st.t < 8.6 / c:
        stp.step()
        front.update(st.t, [float(st.v[s, 2].mean()) for s in sel])
        if arrival[0] is not None and st.t > arrival[0] + 1.5 / c:
            plateau.append(float(st.v[sel[0], 2].mean()))
        if st.t > (zi + (zi - 1.5)) / c + 0.5 / c:  # a reflection from the interface would be back at 1.5 mm
            fine_after.append(float(st.v[fine_sel, 2].mean()))
    assert None not in arrival
    speed = (stations[1] - stations[0]) / (arrival[1] - arrival[0])
    assert speed == pytest.approx(c, rel=0.03)
    assert np.mean(plateau) == pytest.approx(v0, rel=0.05)
    assert np.mean(fine_after) == pytest.approx(v0, rel=0.05)


def _static_column(two_level: bool):
    """Uniaxial-strain compression of a 0.6 x 0.6 x 2.4 mm column over 20 wave transits
    (damped at twice its fundamental rate): the first layer driven along +z, the last
    fixed, every other particle on rollers. Returns (sigma_zz / (M eps) in the z bands
    0.3-0.9, 0.9-1.5 and 1.5-2.1 mm, the particle spacing there dx, dx / 2 dx, 2 dx for the
    two-level column), M = E (1 - nu) / ((1 + nu)(1 - 2 nu)) and eps the driven layer's
    travel over the distance between the driven and fixed layers' centres."""
    from bonesph.sph.step import make_stepper

    dx = 0.1
    if two_level:
        x, vol, hsc, _ = _two_level_column(dx, 12, 6)
    else:
        x, vol, hsc = lattice(6, 6, 24, dx), None, None
    H = 2.4
    top = np.flatnonzero(x[:, 2] < dx)
    bottom = np.flatnonzero(x[:, 2] > x[:, 2].max() - 1e-9)
    c = _par().wave_speed
    T = 20.0 * H / c
    v = 2e-3 * H / T
    rollers = np.setdiff1d(np.arange(len(x)), top)
    lo = Loading(prescribed=top, prescribed_velocity=np.array([0.0, 0.0, v]), roller=rollers,
                 roller_axes=np.where(np.isin(rollers, bottom)[:, None], True, np.array([True, True, False])))
    s = SolverSettings(kernel_correction=True, av_alpha=1.0, artificial_stress_eps=0.0, damping_per_s=2.0 * c / H)
    m = _model(x, dx, lo, s, vol, hsc)
    stp = make_stepper(m)
    st = stp.state
    while st.t < T:
        stp.step()
    z = m.x0[:, 2]
    M = E * (1 - NU) / ((1 + NU) * (1 - 2 * NU))
    strain = v * st.t / (z.max() - z.min())
    return np.array([-st.sig[(z > a) & (z < a + 0.6), 2, 2].mean() / (M * strain) for a in (0.3, 0.9, 1.5)])


def test_static_column_carries_the_same_stress_on_both_sides():
    """A slowly compressed column, fine (dx) in its first half and coarse (2 dx) in its
    second, carries the stress of the same column at one resolution in each band: fine,
    across the interface, coarse.

    Tolerances: the one-resolution column itself reads sigma_zz 1.0-1.04 M eps (its free
    lateral faces and the loading's dynamics: measured), so within 5 % of M eps; the
    two-level column within 2 % of it in every band (measured 0.4-1.3 %): what a change of
    the particle size by 2 changes in a static stress."""
    one = _static_column(False)
    two = _static_column(True)
    np.testing.assert_allclose(one, 1.0, rtol=0.05)
    np.testing.assert_allclose(two, one, rtol=0.02)


@pytest.fixture(scope="module")
def jacketed(tmp_path_factory):
    """A small synthetic block with a resin jacket, at resin_coarsening 1 and 2."""
    from bonesph.experiment.assemble import build_experiment, build_specimen
    from bonesph.experiment.case import parse_case

    def case(k, fine=0):
        return parse_case({
            "name": f"k{k}", "specimen": {"source": "synthetic", "bv_tv": 0.25, "tb_th_mm": 0.22, "tb_sp_mm": 0.45,
                                          "size_mm": [2.2, 2.2, 2.5], "resin_mm": 0.4, "seed": 1,
                                          "resin_coarsening": k, "resin_fine_layers": fine},
            "indenter": {"tip": "cone", "diameter_mm": 1.0, "friction": 0.2},
            "loading": {"depth_mm": 0.8, "depth_from": "contact"}}, source="test")
    c1 = case(1)
    spec = build_specimen(c1)
    return build_experiment(c1, spec), build_experiment(case(2), spec), build_experiment(case(2, 1), spec)


def test_coarse_resin_keeps_the_jackets_volume_mass_and_support(jacketed):
    """resin_coarsening 2: the bone particles as they were; the resin in about an eighth
    as many particles with the fine jacket's volume, mass and centroid (sums: round-off),
    each with 2 h; the coarse bottom layer fixed like the fine one; and a step runs."""
    from bonesph.sph.step import make_stepper

    fine, coarse, _ = jacketed
    mf, mc = fine.model, coarse.model
    bf = mf.materials[0].idx
    bc = mc.materials[0].idx
    assert mf.materials[0].name == mc.materials[0].name == "bone"
    np.testing.assert_array_equal(np.sort(mf.x0[bf], axis=0), np.sort(mc.x0[bc], axis=0))
    rf, rc = mf.materials[1].idx, mc.materials[1].idx
    assert rf.size / 8 <= rc.size < rf.size / 4
    assert mc.volume0[rc].sum() == pytest.approx(mf.volume0[rf].sum(), rel=1e-12)
    assert mc.mass[rc].sum() == pytest.approx(mf.mass[rf].sum(), rel=1e-12)
    cf = (mf.volume0[rf, None] * mf.x0[rf]).sum(axis=0) / mf.volume0[rf].sum()
    cc = (mc.volume0[rc, None] * mc.x0[rc]).sum(axis=0) / mc.volume0[rc].sum()
    np.testing.assert_allclose(cc, cf, atol=1e-9)
    assert not mf.multi_resolution and mc.multi_resolution
    np.testing.assert_allclose(mc.h_particle[rc], 2 * mc.h)
    np.testing.assert_allclose(mc.h_particle[bc], mc.h)
    zc = mc.x0[:, 2].max()  # the base: the bottom layer of bone sites
    fixed_f = mf.loading.fixed
    fixed_c = mc.loading.fixed
    assert np.isin(rc, fixed_c).sum() > 0 and np.isin(rf, fixed_f).sum() > 0
    # every resin particle whose sites reach the base is held: the coarse layer's centres sit dx / 2 above it
    base_c = rc[mc.x0[rc, 2] > zc - mc.spacing_mm]
    assert np.isin(base_c, fixed_c).all()
    assert coarse.derived["resin_coarsening"] == 2 and coarse.derived["resin_particles"] == rc.size
    stp = make_stepper(mc)
    for _ in range(5):
        stp.step()
    assert np.isfinite(stp.state.x).all()


def test_resin_coarsening_needs_resin_particles():
    from bonesph.errors import InputError
    from bonesph.experiment.case import parse_case

    with pytest.raises(InputError, match="resin_coarsening coarsens the resin particles"):
        parse_case({"name": "x", "specimen": {"source": "synthetic", "specimen_row": 1, "jacket": "wall",
                                              "resin_coarsening": 2}}, source="test")
    with pytest.raises(InputError, match="resin_coarsening = 7"):
        parse_case({"name": "x", "specimen": {"source": "synthetic", "specimen_row": 1, "resin_coarsening": 7}},
                   source="test")


def test_resin_fine_layers_keep_the_bond_at_the_bones_spacing(jacketed):
    """resin_fine_layers 1: the resin layer touching the bone as it was (its sites, h),
    the rest coarse; the jacket's volume and mass as the fine one's."""
    fine, _, mixed = jacketed
    mf, mm = fine.model, mixed.model
    rf, rm = mf.materials[1].idx, mm.materials[1].idx
    assert mm.volume0[rm].sum() == pytest.approx(mf.volume0[rf].sum(), rel=1e-12)
    assert mm.mass[rm].sum() == pytest.approx(mf.mass[rf].sum(), rel=1e-12)
    small = rm[mm.h_particle[rm] == mm.h]
    big = rm[mm.h_particle[rm] == 2 * mm.h]
    assert small.size > 0 and big.size > 0 and small.size + big.size == rm.size
    # the kept layer: resin sites of the fine model within one spacing of the bone
    blo, bhi = (np.asarray(b, float) for b in fine.specimen.bone_box_mm)
    out = np.maximum(blo - mf.x0[rf], mf.x0[rf] - bhi).max(axis=1)  # how far out of the bone block
    first = rf[out < mf.spacing_mm]
    np.testing.assert_allclose(np.sort(mm.x0[small], axis=0), np.sort(mf.x0[first], axis=0), atol=1e-12)

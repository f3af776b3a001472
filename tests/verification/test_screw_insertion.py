"""A screw driven into an elastic block at one pitch per turn carves a channel of its own
volume (issue 18's displaced-volume check), measured against the ideal carve."""

from __future__ import annotations

import math

import numpy as np
import pytest


def _empty_volume(points, *, box, dx, g):
    """Volume [mm^3] of the box's voxels (side g) further than 0.9 dx from every particle:
    the space no particle stands for (0.9 dx > sqrt(3)/2 dx, a lattice's farthest point from
    its nearest particle, so an undisturbed lattice has none)."""
    from scipy.spatial import cKDTree

    ax = [np.arange(0.5 * g, L, g) for L in box]
    q = np.stack(np.meshgrid(*ax, indexing="ij"), -1).reshape(-1, 3)
    d, _ = cKDTree(points).query(q)
    return float((d > 0.9 * dx).sum() * g**3)


@pytest.mark.slow  # ~50 s
def test_pitch_coupled_screw_leaves_a_channel_of_its_own_volume():
    """A 1.5 mm V-thread screw (core 0.75 mm, pitch 0.75 mm, frictionless) inserted 1.0 mm
    at one pitch per turn into an elastic block (E 300 MPa, nu 0.3, dx 0.125 mm, fixed
    bottom), then held. The volume no particle stands for inside the block equals that of
    the ideal carve (the initial lattice less the particles within the contact radius of
    the screw at its final pose, measured the same way) within 10 %: a tenth of the volume
    is 0.2 dx of the channel's mean radius (dV/V = 2 dr/r, r ~ 0.55 mm), inside a particle
    spacing. The Gray-Monaghan-Swift artificial stress (eps 0.3) is on: without it the
    block tears behind the thread (measured: 1.37 against 0.65 mm^3, the tensile instability
    of SPH), which is why the screw examples turn it on. Measured with it: 0.638 against
    0.648 mm^3 (the screw's own volume in the block 0.605 mm^3). Sensitive to the set-up: at
    0.8 mm deep, 5 % rim speed, on an 18 x 18 x 12 block it measured 0.366 against 0.436
    (-16 %): the channel closes behind a faster thread. The rotation is the
    pitch's: angle / advance = 2 pi / p."""
    from bonesph.implants.parametric import screw_mesh
    from bonesph.sph.indenters import mesh_indenter
    from bonesph.sph.materials import elastic
    from bonesph.sph.model import Loading
    from bonesph.sph.motion import Segment
    from bonesph.sph.step import make_stepper
    from bonesph.verification.setups import lattice, quasi_static_settings, single_material_model

    dx, n, nz, eps = 0.125, 20, 14, 0.3
    H, W = nz * dx, n * dx
    x = lattice(n, n, nz, dx)
    par = elastic.ElasticParams(youngs_modulus_mpa=300.0, poisson_ratio=0.3, density_t_per_mm3=1.9e-9)
    P, D = 0.75, 1.5
    mesh = screw_mesh(major_diameter_mm=D, minor_diameter_mm=0.75, pitch_mm=P, length_mm=2.5, thread="v")
    c = 0.5 * W
    ind = mesh_indenter(mesh, spacing_mm=0.5 * dx, centre_xy=(c, c), tip_z=-0.5 * dx)
    depth, gap = 1.0, 0.5 * dx
    v = 0.03 * par.wave_speed  # the thread's rim speed
    va = v / math.sqrt(1 + (2 * math.pi * 0.5 * D / P) ** 2)
    segs = (Segment(axial_mm_s=va, omega_rad_s=2 * math.pi * va / P, ramp_s=0.05 / va, end="offset",
                    target=gap + depth),
            Segment(end="time", target=3 * H / par.wave_speed))
    lo = Loading(indenter=ind, indenter_speed_mm_s=v, friction_coefficient=0.0, segments=segs,
                 contact_stiffness_n_per_mm=300.0 * dx, contact_radius_mm=0.5 * dx,
                 fixed=np.flatnonzero(x[:, 2] > H - dx))
    model = single_material_model(x, dx, elastic, par, loading=lo, settings=quasi_static_settings(
        artificial_stress_eps=eps, damping_per_s=0.5 * math.pi * par.wave_speed / (2 * H)))
    stp = make_stepper(model)
    st = stp.state
    while st.indenter_segment < len(segs):
        st = stp.step()
    assert st.indenter_offset_mm == pytest.approx(gap + depth, abs=1e-12)
    assert st.indenter_angle_rad / st.indenter_offset_mm == pytest.approx(2 * math.pi / P, rel=1e-12)
    # the ideal carve: the screw at its final pose (turned back into its frame)
    a, c0 = ind.axis, ind.axis_point_mm + st.indenter_offset_mm * ind.axis
    r = x - c0
    cs, sn = math.cos(-st.indenter_angle_rad), math.sin(-st.indenter_angle_rad)
    body = c0 + r * cs + np.cross(a, r) * sn + np.outer(r @ a, a) * (1 - cs)
    carved = x[ind.phi(body, st.indenter_offset_mm) >= 0.5 * dx]
    box = (W, W, H)
    v_now = _empty_volume(st.x, box=box, dx=dx, g=dx / 4)
    v_ideal = _empty_volume(carved, box=box, dx=dx, g=dx / 4)
    assert v_ideal > 0.2
    assert v_now == pytest.approx(v_ideal, rel=0.10)

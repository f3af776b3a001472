"""The indenter's motion in phases (bonesph.sph.motion, bonesph.experiment.phases) and the
posed indenter (tilted axis, lateral shift) in the compiled contact loop."""

from __future__ import annotations

import math

import numpy as np
import pytest

from bonesph.errors import InputError, SolverError
from bonesph.sph.indenters import Indenter, mesh_indenter, rotation_from_z, tilted_axis
from bonesph.sph.model import State
from bonesph.sph.motion import Segment, move_indenter


def _state() -> State:
    z = np.zeros((1, 3))
    return State(x=z, v=z, rho=np.ones(1), sig=np.zeros((1, 3, 3)), mat=np.zeros((1, 0)), acc=z, f_contact=z)


def _drive(segs, st, dt, n, axis=(0.0, 0.0, 1.0), rim=2.0, force=None):
    for _ in range(n):
        if force is not None:
            st.indenter_force_n = force(st)
        move_indenter(segs, st, dt, axis=np.asarray(axis), v_ref=1.0, rim_mm=rim)
        st.t += dt
    return st


def test_segments_land_on_their_targets_and_keep_the_pitch_coupling():
    """An exact segment's last step is shortened onto its target (offset, angle, lateral:
    to round-off, not to a step's travel of ~1e-3 mm); a pitch-coupled insertion keeps
    angle / advance = 2 pi / pitch throughout (both scaled by the same factor); a hold
    lasts its time; after the last segment the indenter rests."""
    p = 2.75
    v = 1.0
    segs = (Segment(axial_mm_s=v, omega_rad_s=2 * math.pi * v / p, ramp_s=0.05, end="offset", target=1.2345),
            Segment(end="time", target=0.1),
            Segment(omega_rad_s=-3.0, end="angle", target=0.5),
            Segment(lateral_mm_s=(0.0, 0.8, 0.0), end="lateral", target=0.333),
            Segment(axial_mm_s=-v, end="offset", target=0.2))
    st = _state()
    dt = 1.1e-3
    seen = []
    for _ in range(20000):
        move_indenter(segs, st, dt, axis=np.array([0.0, 0.0, 1.0]), v_ref=v, rim_mm=3.25)
        st.t += dt
        if st.indenter_segment == 0 and st.indenter_offset_mm > 0:
            seen.append(st.indenter_angle_rad / st.indenter_offset_mm)
        if st.indenter_segment == 1 and not seen[-1] == "end of insertion":
            assert st.indenter_offset_mm == pytest.approx(1.2345, abs=1e-12)
            angle_in = st.indenter_angle_rad
            assert angle_in == pytest.approx(2 * math.pi * 1.2345 / p, rel=1e-12)
            seen.append("end of insertion")
            t_hold = st.t
        if st.indenter_segment == 2 and seen[-1] == "end of insertion":
            assert st.t - t_hold == pytest.approx(0.1, abs=dt)
            seen.append("end of hold")
        if st.indenter_segment == 5:
            break
    ratios = np.array([r for r in seen if not isinstance(r, str)])
    np.testing.assert_allclose(ratios, 2 * math.pi / p, rtol=1e-12)
    assert st.indenter_angle_rad == pytest.approx(0.5, abs=1e-12)
    assert st.indenter_lateral_mm[1] == pytest.approx(0.333, abs=1e-12) and st.indenter_lateral_mm[0] == 0
    assert st.indenter_offset_mm == pytest.approx(0.2, abs=1e-12)
    move_indenter(segs, st, dt, axis=np.array([0.0, 0.0, 1.0]), v_ref=v, rim_mm=3.25)
    assert st.indenter_speed == 0 and st.indenter_omega_rad_s == 0 and not st.indenter_velocity_mm_s.any()
    # the path grows at least at v_ref (holds too)
    assert st.indenter_path_mm >= st.t * v * (1 - 1e-9)


def test_force_limited_segments_reverse_at_the_force_and_stop_past_their_limit():
    """Cycles between two forces: loading ends where F reaches F_max, unloading where it
    falls to F_min (a linear spring F = 100 N/mm x offset here); a force never reached
    before the displacement limit stops the run with the force named."""
    segs = (Segment(axial_mm_s=1.0, end="force_up", target=30.0, limit=1.0, label="cycle 1 load"),
            Segment(axial_mm_s=-1.0, end="force_down", target=10.0, limit=0.0, label="cycle 1 unload"))
    st = _drive(segs, _state(), 1e-3, 2000, force=lambda s: 100.0 * s.indenter_offset_mm)
    assert st.indenter_segment == 2
    # reversed at 0.3 mm (within a step) and stopped at 0.1 mm (within a step)
    assert st.indenter_offset_mm == pytest.approx(0.1, abs=2e-3)
    with pytest.raises(SolverError, match="did not rise to 300 N"):
        _drive((Segment(axial_mm_s=1.0, end="force_up", target=300.0, limit=1.0, label="cycle 1 load"),),
               _state(), 1e-3, 2000, force=lambda s: 100.0 * s.indenter_offset_mm)


def test_phases_are_checked_in_order_before_the_run():
    from bonesph.experiment.case import parse_case
    from bonesph.experiment.phases import plan_motion

    def plan(*phases, room=6.0):
        case = parse_case({"loading": {"phases": list(phases)}})
        return plan_motion(case.loading.phases, gap_mm=0.1, v_ref=1.0, ramp_s=0.01, rim_mm=3.25,
                           axis=np.array([0.0, 0.0, 1.0]), hold_s=0.5, max_depth_mm=room)

    ok = plan({"kind": "insert", "depth_mm": 4.0, "pitch_mm": 2.0}, {"kind": "hold"}, {"kind": "pull"},
              {"kind": "cycles", "count": 3, "depth_min_mm": 1.0, "depth_max_mm": 2.0})
    assert [s.label for s in ok.segments][:3] == ["insert", "hold", "pull-out"] and len(ok.segments) == 9
    ins = ok.segments[0]
    # the thread's rim moves at v_ref: v_a sqrt(1 + (2 pi r / p)^2) = v_ref
    assert ins.axial_mm_s * math.hypot(1.0, 2 * math.pi * 3.25 / 2.0) == pytest.approx(1.0, rel=1e-12)
    assert ins.omega_rad_s / ins.axial_mm_s == pytest.approx(2 * math.pi / 2.0, rel=1e-12)
    assert ok.segments[1].target == 0.5  # the hold's default
    # a back-out turns the screw back: insert 4 mm, back out to 1 mm, then turn 30 degrees
    back = plan({"kind": "insert", "depth_mm": 4.0, "pitch_mm": 2.0}, {"kind": "insert", "depth_mm": 1.0,
                                                                      "pitch_mm": 2.0},
                {"kind": "turn", "angle_deg": 30.0})
    assert back.segments[2].target == pytest.approx(2 * math.pi * (4.1 - 3.0) / 2.0 + math.radians(30), rel=1e-12)
    with pytest.raises(InputError, match="not known before the run"):
        plan({"kind": "cycles", "count": 1, "force_min_n": 1.0, "force_max_n": 5.0},
             {"kind": "insert", "depth_mm": 4.0, "pitch_mm": 2.0}, {"kind": "turn", "angle_deg": 30.0})
    left = plan({"kind": "insert", "depth_mm": 4.0, "pitch_mm": 2.0, "hand": "left"})
    assert left.segments[0].omega_rad_s < 0
    with pytest.raises(InputError, match="not deeper"):
        plan({"kind": "push", "depth_mm": 3.0}, {"kind": "push", "depth_mm": 2.0})
    with pytest.raises(InputError, match="not shallower"):
        plan({"kind": "push", "depth_mm": 3.0}, {"kind": "pull", "depth_mm": 3.5})
    with pytest.raises(InputError, match="past the 6.00 mm"):
        plan({"kind": "push", "depth_mm": 7.0})
    for bad, msg in (({"kind": "insert", "depth_mm": 4.0}, "needs pitch_mm"),
                     ({"kind": "push", "depth_mm": 1.0, "angle_deg": 3.0}, "takes no angle_deg"),
                     ({"kind": "cycles", "count": 2, "depth_min_mm": 1.0}, "below the upper"),
                     ({"kind": "cycles", "count": 2, "depth_min_mm": 1.0, "depth_max_mm": 2.0, "force_max_n": 3.0},
                      "give one pair"),
                     ({"kind": "turn", "angle_deg": 0.0}, "must turn")):
        with pytest.raises(InputError, match=msg):
            parse_case({"loading": {"phases": [bad]}})


def test_resolved_case_with_phases_reads_back_the_same():
    from bonesph.experiment.case import parse_case, resolved_toml
    import tomllib

    case = parse_case({"indenter": {"tilt_deg": 15.0, "tilt_azimuth_deg": 90.0},
                       "loading": {"phases": [{"kind": "insert", "depth_mm": 4.0, "pitch_mm": 2.0},
                                              {"kind": "lateral", "distance_mm": 0.5, "direction_deg": 45.0}]}})
    again = parse_case(tomllib.loads(resolved_toml(case)))
    assert again == case


def test_tilted_and_shifted_indenter_compiled_loop_equals_numpy():
    """A tilted (20 deg), turned, laterally shifted mesh indenter moving along a tilted
    velocity: the compiled CPU contact loop (posed by the lateral shift it is given) and the
    NumPy contact_forces on the particles shifted back agree to round-off; the tilted mesh's
    SDF equals the tilted analytic rod's within the grid's interpolation error."""
    import trimesh

    from bonesph.sph.backends import cpu_loops
    from bonesph.sph.contact import contact_forces

    axis = tilted_axis(20.0, 30.0)
    assert np.allclose(rotation_from_z(axis) @ [0, 0, 1], axis)
    rod = trimesh.creation.revolve(np.array([(0.0, -4.0), (1.0, -4.0), (1.0, 0.0), (0.0, 0.0)]), sections=64)
    ind = mesh_indenter(rod, spacing_mm=0.05, centre_xy=(0.2, -0.1), tip_z=-0.3, axis=axis)
    flat = Indenter.flat(diameter_mm=2.0, centre_xy=(0.2, -0.1), tip_z=-0.3, length_mm=4.0, axis=axis)
    rng = np.random.default_rng(5)
    pts = ind.tip + rng.uniform(-1.5, 1.5, (4000, 3))
    near = np.abs(flat.phi(pts)) < 0.15  # inside the grid's band (|phi| is clamped beyond it)
    err = np.abs(ind.phi(pts[near]) - flat.phi(pts[near]))
    # as for the untilted rod (test_indenters): faces to ~1e-3 mm (the 64-gon's chords
    # r (1 - cos(pi/64)) = 1.2e-3 mm), the rims rounded over about a cell (bound g / 3)
    assert np.median(err) < 2e-3 and err.max() < 0.05 / 3
    lat = np.array([0.05, -0.03, 0.0])
    lat -= (lat @ axis) * axis
    offset, angle, omega, v_reg = 0.4, 0.3, 1.5, 0.05
    v_ind = 0.7 * axis + np.array([0.1, 0.2, 0.0])
    pos = rng.uniform([-2, -2, -1.5], [2.5, 2, 0.8], (6000, 3))
    vel = rng.normal(0, 0.5, pos.shape)
    res = contact_forces(pos - lat, vel, ind, offset, v_ind, contact_radius_mm=0.05, stiffness_n_per_mm=300.0,
                         friction_coefficient=0.2, v_reg=v_reg, angle_rad=angle, omega_rad_s=omega)
    n = pos.shape[0]
    f, diss, flag, torque = np.zeros((n, 3)), np.zeros(n), np.zeros(n, np.int64), np.zeros(n)
    cpu_loops.contact(pos, vel, np.zeros_like(pos), np.ones(n), 0.0, *v_ind, *lat, offset, angle, omega, ind.pack(),
                      0.05, 300.0, 0.2, v_reg, f, diss, flag, torque)
    assert res.n_contact > 50 and flag.sum() == res.n_contact
    np.testing.assert_allclose(f, res.forces, rtol=0, atol=1e-9)
    assert torque.sum() == pytest.approx(res.torque_nmm, rel=1e-9)


def test_screw_examples_write_a_mesh_and_a_case_that_loads_back(tmp_path):
    """`--example screw|screw-quick` write implant.stl and example_case.toml beside it; the
    case reads back (the mesh found beside the case), inserts at the screw's pitch, holds
    and pulls out, with the artificial stress on; an unknown example is refused."""
    from bonesph.experiment.case import load_case
    from bonesph.experiment.screw_example import SCREW, write_screw_example
    from bonesph.sph.mesh_sdf import load_mesh

    for which in ("screw-quick", "screw"):
        path = write_screw_example(which, tmp_path / which)
        case = load_case(path)
        assert [p.kind for p in case.loading.phases] == ["insert", "hold", "pull"]
        assert case.loading.phases[0].pitch_mm == SCREW["pitch_mm"]
        assert case.solver.artificial_stress_eps == pytest.approx(0.3)
        assert load_case(path).indenter.mesh == str((tmp_path / which / "implant.stl").resolve())
        assert load_mesh(tmp_path / which / "implant.stl").is_watertight
    with pytest.raises(InputError, match="unknown"):
        write_screw_example("screw-huge", tmp_path / "x")

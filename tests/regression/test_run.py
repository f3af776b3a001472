"""The experiment end to end on a small synthetic specimen: both tips, the compaction
pattern, the run folder, kill-and-resume."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from bonesph.errors import InputError


def _case(tip: str, specimen=None, **loading):
    specimen = specimen or {}
    from bonesph.experiment.case import parse_case

    return parse_case({
        "name": f"small-{tip}",
        "specimen": {"source": "synthetic", "bv_tv": 0.25, "tb_th_mm": 0.22, "tb_sp_mm": 0.45,
                     "size_mm": [3.0, 3.0, 4.0], "resin_mm": 0.14, "seed": 3, **specimen},
        "indenter": {"tip": tip, "diameter_mm": 1.2},
        "loading": {"depth_mm": 1.4, "depth_from": "contact", **loading},
        "output": {"density_mm": 0.7, "snapshot_mm": 0.7, "frame_mm": 0.35, "checkpoint_mm": 0.2},
    }, source="test")


@pytest.fixture(scope="module")
def specimen():
    from bonesph.experiment.assemble import build_specimen

    return build_specimen(_case("flat"))


@pytest.fixture(scope="module")
def flat_run(specimen, tmp_path_factory):
    from bonesph.experiment.run import run_case

    out = tmp_path_factory.mktemp("flat")
    return out, run_case(_case("flat"), out, specimen=specimen, echo=lambda s: None)


def test_run_folder_holds_every_output(flat_run):
    from bonesph.experiment.records import FORCE_COLUMNS, read_force_log
    from bonesph.io.vtk import read_vtp

    out, summary = flat_run
    from bonesph.experiment.figures import ffmpeg_executable

    video = "compaction.mp4" if ffmpeg_executable() else "compaction.gif"
    for name in ("case.toml", "run.json", "specimen.h5", "force_displacement.csv", "force_displacement.png",
                 video, "summary.json", "snapshots.pvd", "checkpoint.h5"):
        assert (out / name).is_file(), name
    assert json.loads((out / "run.json").read_text())["status"] == "complete"
    assert sorted(p.name for p in (out / "density").glob("*.tif")) == [
        "density_00.00mm.tif", "density_00.70mm.tif", "density_01.40mm.tif"]
    assert len(list((out / "compaction").glob("*.png"))) == 3
    log = read_force_log(out / "force_displacement.csv")
    assert list(log) == list(FORCE_COLUMNS)
    assert np.all(np.diff(log["displacement_mm"]) > 0)
    pos, data = read_vtp(sorted((out / "snapshots").glob("*.vtp"))[-1])
    for field in ("stress_MPa", "eq_plastic_strain", "density_change", "material_id", "velocity_mm_s"):
        assert field in data
    # the energy ledger balances (explicit leapfrog, quasi-static: within 5 %, issue 3 case 9)
    assert abs(summary["energy_balance_error_rel"]) < 0.05
    # the bone yields under the punch: plastic dissipation is booked
    assert log["plastic_mJ"][-1] > 0


def test_density_volume_is_micro_ct_like(flat_run, specimen):
    """The intact volume (depth 0) holds the bone's mass: sum(rho) dV = bone mass."""
    import tifffile

    out, _ = flat_run
    rho = tifffile.imread(out / "density" / "density_00.00mm.tif").astype(np.float64) * 1e-9  # g/cm^3 -> t/mm^3
    voxel = 0.5 * specimen.spacing_mm[0]
    bone_mass = float(specimen.volumes[specimen.material_ids == 0].sum()) * 1.9e-9
    # cloud-in-cell drops only the weight beyond the grid's outer voxel centres (half a voxel)
    assert rho.sum() * voxel**3 == pytest.approx(bone_mass, rel=0.02)


def test_flat_tip_compacts_ahead_cone_at_the_sides(flat_run, specimen, tmp_path):
    """The study's observation (SPEC section 4): a bolus ahead of a flat tip, compaction
    pushed to the sides by a cone. Same specimen, same depth: the flat tip's bolus index
    (ahead - side) / (|ahead| + |side|) must be the larger."""
    from bonesph.experiment.run import run_case

    _, flat = flat_run
    cone = run_case(_case("cone"), tmp_path / "cone", specimen=specimen, echo=lambda s: None)
    f, c = flat["compaction"]["final"], cone["compaction"]["final"]
    assert f["bolus_index"] > c["bolus_index"], (f, c)
    assert f["ahead_gain"] > 0


def test_killed_run_resumes_to_the_same_force_curve(flat_run, specimen, tmp_path):
    """Stop a run mid-way (as a kill would: after a checkpoint, with more steps done past
    it), check what it left is readable, resume, and compare with the uninterrupted run.
    Both rebuild their neighbour lists at every checkpoint, so the curves agree to
    float64 round-off (1e-9 relative on forces of order 1 N)."""
    from bonesph.experiment.records import read_force_log
    from bonesph.experiment.run import RunInterrupted, run_case

    out_ref, _ = flat_run
    out = tmp_path / "killed"
    case = _case("flat")
    with pytest.raises(RunInterrupted):
        run_case(case, out, specimen=specimen, echo=lambda s: None, max_steps=1500)
    assert json.loads((out / "run.json").read_text())["status"] == "interrupted"
    partial = read_force_log(out / "force_displacement.csv")
    assert 0 < partial["step"].size
    with pytest.raises(InputError, match="already holds a run"):
        run_case(case, out, specimen=specimen, echo=lambda s: None)
    with pytest.raises(InputError, match="differs"):
        run_case(_case("cone"), out, resume=True, echo=lambda s: None)
    # a checkpoint whose particles are not the model's (another bonesph version's order)
    import h5py

    with h5py.File(out / "checkpoint.h5", "r+") as h:
        good = h.attrs["progress"]
        h.attrs["progress"] = json.dumps({**json.loads(good), "model_fingerprint": "0" * 40})
    with pytest.raises(InputError, match="other particles"):
        run_case(case, out, resume=True, echo=lambda s: None)
    with h5py.File(out / "checkpoint.h5", "r+") as h:
        h.attrs["progress"] = good
    run_case(case, out, resume=True, echo=lambda s: None)
    ref = read_force_log(out_ref / "force_displacement.csv")
    got = read_force_log(out / "force_displacement.csv")
    np.testing.assert_array_equal(got["step"], ref["step"])
    np.testing.assert_allclose(got["force_N"], ref["force_N"], rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(got["displacement_mm"], ref["displacement_mm"], rtol=1e-12)


def test_forces_scale_exactly_with_the_material_stress_scale(specimen, tmp_path):
    """Similarity of the rate-independent model: E, f_y, f_r times s (eps_f, nu, rho kept)
    and the default loading (speed a fixed fraction of the wave speed, penalty stiffness
    proportional to E) give the same trajectory in s^-1/2 the time and s times the force.
    With s = 4 every rescaling is by a power of 2, so it holds to round-off; the
    calibration's closed-form force scale rests on it. The rigid-wall jacket keeps the
    resin (whose modulus does not scale) out of it."""
    from bonesph.experiment.records import read_force_log
    from bonesph.experiment.run import run_case

    forces = []
    for s in (1.0, 4.0):
        c = _case("flat", specimen={"jacket": "wall"}, depth_mm=0.25)
        c = c.model_copy(update={"materials": c.materials.model_copy(update={"bone": c.materials.bone.model_copy(
            update={"youngs_modulus_mpa": 300.0 * s, "yield_stress_mpa": 5.0 * s, "residual_stress_mpa": 1.0 * s})})})
        run_case(c, tmp_path / f"s{s:g}", specimen=specimen, echo=lambda m: None)
        forces.append(read_force_log(tmp_path / f"s{s:g}" / "force_displacement.csv"))
    np.testing.assert_array_equal(forces[0]["step"], forces[1]["step"])
    np.testing.assert_allclose(forces[1]["force_N"], 4.0 * forces[0]["force_N"], rtol=1e-9, atol=1e-12)
    assert forces[0]["force_N"].max() > 0


def test_partial_volume_particles_are_the_material_scaled_by_phi_to_the_k(specimen, tmp_path):
    """The partial fill rule scales each bone particle's stresses by phi^k. With every
    bone fraction 0.5 and k = 2 (scale 1/4) the run must equal, to round-off, the study's
    rule with E, f_y, f_r / 4 (the similarity of the rate-independent law), when the
    speed and the contact penalty are the same absolute numbers in both (the partial run
    keeps the tissue's E in the default penalty k = factor E dx, so the scaled run's
    factor is 4x). The scale 1/4 and its inverse are powers of 2: every rescaling is
    exact. Then the energy ledger with the specimen's own, non-uniform phi closes to the
    time-discretisation error (external work = internal + dissipated + kinetic)."""
    from dataclasses import replace

    from bonesph.experiment.records import read_force_log
    from bonesph.experiment.run import run_case

    half = replace(specimen, bone_fraction=np.full(specimen.particle_count, 0.5, np.float32))
    base = _case("flat", specimen={"jacket": "wall"}, depth_mm=0.25, speed_mm_s=4000.0)
    partial = base.model_copy(update={"specimen": base.specimen.model_copy(
        update={"fill_rule": "partial", "partial_exponent": 2.0})})
    b = base.materials.bone
    scaled = base.model_copy(update={
        "materials": base.materials.model_copy(update={"bone": b.model_copy(update={
            "youngs_modulus_mpa": b.youngs_modulus_mpa / 4, "yield_stress_mpa": b.yield_stress_mpa / 4,
            "residual_stress_mpa": b.residual_stress_mpa / 4})}),
        "solver": base.solver.model_copy(update={"contact_stiffness_factor": 4 * base.solver.contact_stiffness_factor})})
    run_case(partial, tmp_path / "partial", specimen=half, echo=lambda m: None)
    run_case(scaled, tmp_path / "scaled", specimen=half, echo=lambda m: None)
    got, ref = (read_force_log(tmp_path / d / "force_displacement.csv") for d in ("partial", "scaled"))
    np.testing.assert_array_equal(got["step"], ref["step"])
    np.testing.assert_allclose(got["force_N"], ref["force_N"], rtol=1e-9, atol=1e-12)
    assert ref["force_N"].max() > 0

    own = partial.model_copy(update={"specimen": partial.specimen.model_copy(update={"partial_exponent": 1.0})})
    summary = run_case(own, tmp_path / "own", specimen=specimen, echo=lambda m: None)
    assert summary["derived"]["fill_rule"] == "partial"
    phi = specimen.bone_fraction[specimen.material_ids == 0].astype(float)
    assert summary["derived"]["bone_volume_fraction_model"] == pytest.approx(
        phi.sum() * specimen.volumes[0] / np.prod(np.subtract(*specimen.bone_box_mm[::-1])), rel=1e-9)
    assert abs(summary["energy_balance_error_rel"]) < 0.05  # as the study rule's run (flat_run)


def test_a_strength_exponent_apart_stretches_the_curve_in_strain(specimen, tmp_path):
    """partial_strength_ratio rho: modulus phi^k, flow stresses phi^(rho k). With every
    bone fraction 0.5, k = 2 and rho = 0.5 (stress scale s = 1/2, strain scale r = 1/2)
    the run must equal, to round-off, the study's rule with E / 4, f_y / 2, f_r / 2 and the
    fracture strain x 2 (the law under r D is the material's curve stretched by s in
    stress and 1/r in strain: sigma(eps) = s sigma_mat(r eps)), penalty as in the test
    above. Every scale is a power of 2, so each rescaling is exact. rho = 1 gives no
    strain scale."""
    from dataclasses import replace

    from bonesph.experiment.bone_model import partial_volume_scale
    from bonesph.experiment.records import read_force_log
    from bonesph.experiment.run import run_case

    half = replace(specimen, bone_fraction=np.full(specimen.particle_count, 0.5, np.float32))
    base = _case("flat", specimen={"jacket": "wall"}, depth_mm=0.25, speed_mm_s=4000.0)
    partial = base.model_copy(update={"specimen": base.specimen.model_copy(
        update={"fill_rule": "partial", "partial_exponent": 2.0, "partial_strength_ratio": 0.5})})
    b = base.materials.bone
    scaled = base.model_copy(update={
        "materials": base.materials.model_copy(update={"bone": b.model_copy(update={
            "youngs_modulus_mpa": b.youngs_modulus_mpa / 4, "yield_stress_mpa": b.yield_stress_mpa / 2,
            "residual_stress_mpa": b.residual_stress_mpa / 2, "fracture_strain": b.fracture_strain * 2})}),
        "solver": base.solver.model_copy(update={"contact_stiffness_factor": 4 * base.solver.contact_stiffness_factor})})
    summary = run_case(partial, tmp_path / "partial", specimen=half, echo=lambda m: None)
    run_case(scaled, tmp_path / "scaled", specimen=half, echo=lambda m: None)
    got, ref = (read_force_log(tmp_path / d / "force_displacement.csv") for d in ("partial", "scaled"))
    np.testing.assert_array_equal(got["step"], ref["step"])
    np.testing.assert_allclose(got["force_N"], ref["force_N"], rtol=1e-9, atol=1e-12)
    # the bone yields in this run (else the strain scale would not be tested)
    assert ref["plastic_mJ"].max() > 0.01 * ref["internal_mJ"].max() > 0
    # the plastic dissipation is the equivalent material's, s / r times the law's own
    np.testing.assert_allclose(got["plastic_mJ"], ref["plastic_mJ"], rtol=1e-9, atol=1e-15)
    assert summary["derived"]["partial_strength_ratio"] == 0.5

    # the scales themselves: s = phi^(rho k), r = phi^(k (1 - rho)); rho = 1 has no strain scale
    phi = np.array([0.5, 0.25, 1.0, 0.3])
    bone = np.array([True, True, True, False])
    s, r = partial_volume_scale(partial, phi, bone)
    np.testing.assert_allclose(s, [0.5, 0.25, 1.0, 1.0], rtol=1e-15)
    np.testing.assert_allclose(r, [0.5, 0.25, 1.0, 1.0], rtol=1e-15)
    one = partial.model_copy(update={"specimen": partial.specimen.model_copy(update={"partial_strength_ratio": 1.0})})
    s1, r1 = partial_volume_scale(one, phi, bone)
    assert r1 is None
    np.testing.assert_allclose(s1, [0.25, 0.0625, 1.0, 1.0], rtol=1e-15)


def test_depth_counted_from_the_rezeroing_point(specimen, tmp_path):
    """depth_from = "zero_force" (the default): the run goes on until the re-zeroed
    displacement reaches the depth, so the study's curve has all of its millimetres."""
    from bonesph.experiment.run import run_case

    case = _case("cone", depth_mm=0.4, depth_from="zero_force", zero_force_n=0.1)
    s = run_case(case, tmp_path / "cone", specimen=specimen, echo=lambda s: None)
    z = s["processed_curve"]["zero_at_displacement_mm"]
    assert z is not None and z > 0.05  # the cone needs some travel to build up 0.1 N
    assert s["depth_reached"] and s["travel_mm"] - z >= 0.4 - 1e-6
    # it stops within one force sample (0.02 mm) plus one step of the target
    assert s["travel_mm"] - z <= 0.4 + 0.03


@pytest.mark.parametrize("tip", ["flat", pytest.param("cone", marks=pytest.mark.slow)])
def test_a_meshed_rod_indents_like_the_analytic_one(specimen, tmp_path, tip):
    """The flat rod and the 55-degree cone as triangle meshes (their SDF sampled on a grid
    of half the particle spacing, trilinear) give the analytic SDF's force within 2 %
    (issue 18) over the second half of the run (mean), and within 10 % at each of its
    samples; the first contact is an impact whose ringing any change of the geometry
    shifts (measured: up to 17 % at single early samples), and single struts breaking a
    sample earlier or later move single samples by up to 7.5 %. The grid SDF is exact on the
    flat faces and rounds the rims over one cell."""
    import trimesh

    from bonesph.experiment.records import read_force_log
    from bonesph.experiment.run import run_case
    from bonesph.sph.indenters import cone_length_mm

    d = 1.2
    top = cone_length_mm(d, 55.0) if tip == "cone" else 0.0
    profile = np.array([(0.0, -3.0), (0.5 * d, -3.0), (0.5 * d, 0.0), (0.0, top)])
    mesh = trimesh.creation.revolve(profile, sections=256)  # watertight, the tip at its largest z
    path = tmp_path / f"{tip}.stl"
    mesh.export(path)
    base = _case(tip, specimen={"jacket": "wall"}, depth_mm=0.3 if tip == "flat" else 1.0)
    meshed = base.model_copy(update={"indenter": base.indenter.model_copy(update={"mesh": str(path)})})
    run_case(base, tmp_path / "analytic", specimen=specimen, echo=lambda m: None)
    run_case(meshed, tmp_path / "mesh", specimen=specimen, echo=lambda m: None)
    a, m = (read_force_log(tmp_path / k / "force_displacement.csv") for k in ("analytic", "mesh"))
    n = min(len(a["force_N"]), len(m["force_N"]))
    late = slice(n // 2, n)
    fa, fm = a["force_N"][late], m["force_N"][late]
    assert fa.min() > 0.1 and fa.size >= 5
    assert fm.mean() == pytest.approx(fa.mean(), rel=0.02)
    np.testing.assert_allclose(fm, fa, rtol=0.10)


@pytest.mark.slow  # 27 s; tests/unit/test_motion.py checks every segment kind in the default run
def test_a_run_in_phases_pushes_holds_turns_and_pulls_out(specimen, tmp_path):
    """push to 0.4 mm, hold, turn 30 degrees, pull out: every segment ends on its
    target (the displacement and the angle logged at its last row), the pull-out force is
    a pull (the bone holds the rod back: axial force < 0 while it leaves), the summary
    and phases.png are written, and the frictionless-in-spirit torque of a turning
    axisymmetric rod stays at the friction's scale (mu F r at most)."""
    from bonesph.experiment.records import read_force_log
    from bonesph.experiment.run import run_case

    from bonesph.experiment.case import parse_case

    data = _case("flat").model_dump(mode="python")
    data["loading"] = {"phases": [{"kind": "push", "depth_mm": 0.4}, {"kind": "hold", "duration_s": 2e-5},
                                  {"kind": "turn", "angle_deg": 30.0}, {"kind": "pull", "depth_mm": 0.0}]}
    data["output"].update(checkpoint_mm=0.5)
    case = parse_case(data, source="test")
    out = tmp_path / "phases"
    s = run_case(case, out, specimen=specimen, echo=lambda m: None)
    log = read_force_log(out / "force_displacement.csv")
    seg = log["segment"].astype(int)
    last = {k: int(np.flatnonzero(seg == k)[-1]) for k in range(4)}
    assert log["displacement_mm"][last[0]] == pytest.approx(0.4, abs=1e-9)
    assert log["angle_deg"][last[2]] == pytest.approx(30.0, abs=1e-9)
    assert log["displacement_mm"][last[3]] == pytest.approx(0.0, abs=1e-9)
    assert np.all(np.diff(log["path_mm"]) > 0)
    assert s["depth_reached"] and s["peak_push_in_force_n"] > 0.2
    assert s["peak_pullout_force_n"] is not None and s["peak_pullout_force_n"] > 0
    assert s["peak_insertion_torque_nmm"] is not None
    # Coulomb bound on the turning rod's torque: mu F a (a = 0.6 mm, mu = 0.15), F the
    # largest axial force, 5 % for the rim particles' radial push
    assert s["peak_insertion_torque_nmm"] <= 0.15 * s["peak_push_in_force_n"] * 0.6 * 1.05
    assert [p["label"] for p in s["phases"]] == ["push-in", "hold", "turn", "pull-out"]
    assert (out / "phases.png").is_file()
    # killed during the turn or the pull and resumed: the same curve as the uninterrupted
    # run (the segment, its start and the path are in the checkpoint; float64 round-off)
    from bonesph.experiment.run import RunInterrupted

    cut = tmp_path / "phases-cut"
    with pytest.raises(RunInterrupted):
        run_case(case, cut, specimen=specimen, echo=lambda m: None, max_steps=int(0.7 * s["steps"]))
    run_case(case, cut, resume=True, echo=lambda m: None)
    again = read_force_log(cut / "force_displacement.csv")
    assert again["step"].size == log["step"].size
    np.testing.assert_allclose(again["force_N"], log["force_N"], rtol=1e-9, atol=1e-12)
    np.testing.assert_array_equal(again["segment"], log["segment"])
    np.testing.assert_allclose(again["angle_deg"], log["angle_deg"], rtol=1e-12, atol=1e-12)


def test_a_tilted_cone_pushed_sideways_feels_the_bone_push_back(specimen, tmp_path):
    """Off-axis: a cone tilted 20 degrees about its tip (towards +x) goes in along its own
    axis to 0.8 mm, then is pushed 0.15 mm towards +y (cut-out): the bone pushes back on it
    along -y (force_y_N at the push's end < 0, and below the least it felt going in, where
    the porous bone's sideways forces scatter about zero), and the run records the
    tilted axis."""
    from bonesph.experiment.case import parse_case
    from bonesph.experiment.records import read_force_log
    from bonesph.experiment.run import run_case

    data = _case("cone").model_dump(mode="python")
    data["indenter"].update(tilt_deg=20.0, tilt_azimuth_deg=0.0)
    data["loading"] = {"phases": [{"kind": "push", "depth_mm": 0.8},
                                  {"kind": "lateral", "distance_mm": 0.15, "direction_deg": 90.0}]}
    s = run_case(parse_case(data, source="test"), tmp_path / "tilt", specimen=specimen, echo=lambda m: None)
    assert s["derived"]["indenter_axis"] == pytest.approx([math.sin(math.radians(20)), 0.0,
                                                           math.cos(math.radians(20))])
    log = read_force_log(tmp_path / "tilt" / "force_displacement.csv")
    push = log["segment"] == 1
    fy = log["force_y_N"]
    assert fy[push][-1] < 0 and fy[push].min() < fy[~push].min()
    assert log["displacement_mm"][push] == pytest.approx(0.8, abs=1e-9)  # no axial motion while pushed across

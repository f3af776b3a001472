"""Case files, units, the processed force curve and the density/compaction analysis."""

from __future__ import annotations

import tomllib

import numpy as np
import pytest

from bonesph.errors import InputError


# ------------------------------------------------------------------------------- units
def test_units_convert_and_reject_wrong_dimensions():
    from bonesph.experiment.units import parse_quantity

    assert parse_quantity("0.5 cm", "length", "k") == pytest.approx(5.0)
    assert parse_quantity("250 um", "length", "k") == pytest.approx(0.25)
    assert parse_quantity("0.3 GPa", "stress", "k") == pytest.approx(300.0)
    assert parse_quantity("1.9 g/cm3", "density", "k") == pytest.approx(1.9e-9)
    assert parse_quantity("0.5 mm/min", "speed", "k") == pytest.approx(0.5 / 60)
    assert parse_quantity("7", "length", "k") == 7.0
    with pytest.raises(ValueError, match="unit of stress, not of length"):
        parse_quantity("5 MPa", "length", "indenter.diameter_mm")
    with pytest.raises(ValueError, match="unknown unit"):
        parse_quantity("5 furlong", "length", "k")


# ------------------------------------------------------------------------------- cases
def _case(**sections):
    from bonesph.experiment.case import parse_case

    data = {"specimen": {"source": "synthetic", "bv_tv": 0.2, "tb_th_mm": 0.2, "tb_sp_mm": 0.5,
                         "size_mm": [4.0, 4.0, 6.0]},
            "indenter": {"diameter_mm": 2.0}, "loading": {"depth_mm": 2.0}}
    for k, v in sections.items():
        data.setdefault(k, {}).update(v)
    return parse_case(data, source="t.toml")


@pytest.mark.parametrize("sections, message", [
    ({"specimen": {"colour": "red"}}, "specimen.colour: unknown key"),
    ({"indenter": {"diameter_mm": "2 MPa"}}, "MPa is a unit of stress"),
    ({"materials": {"bone": {"youngs_modulus_mpa": -300}}}, "youngs_modulus_mpa = -300.0 is not a positive"),
    ({"materials": {"resin": {"poisson_ratio": 0.6}}}, "poisson_ratio = 0.6"),
    ({"indenter": {"tip": "screw"}}, "indenter.tip"),
    ({"loading": {"depth_mm": "ten"}}, "loading"),
    ({"indenter": {"friction": -0.1}}, "friction"),
    ({"solver": {"cfl": 2.0}}, "solver setting cfl = 2.0 is out of range"),
])
def test_bad_cases_name_the_key(sections, message):
    with pytest.raises(InputError, match=message):
        _case(**sections)


@pytest.mark.parametrize("sections, message", [
    ({"indenter": {"diameter_mm": 4.0}}, "not smaller than the specimen"),
    ({"indenter": {"diameter_mm": 2.0, "centre_xy_mm": [0.5, 2.0]}}, "reaches past the bone block"),
    ({"loading": {"depth_mm": 5.9}}, "goes beyond the specimen"),
])
def test_impossible_geometry_stops_before_computing(sections, message):
    from bonesph.experiment.assemble import precheck

    with pytest.raises(InputError, match=message):
        precheck(_case(**sections))


def test_example_cases_validate_and_resolved_toml_round_trips(tmp_path):
    from bonesph.experiment.case import example_case, load_case, parse_case, resolved_toml

    for tip in ("flat", "cone"):
        path = tmp_path / f"{tip}.toml"
        path.write_text(example_case(tip))
        case = load_case(path)
        assert case.indenter.tip == tip and case.indenter.friction == 0.15  # the study's mu
        again = parse_case(tomllib.loads(resolved_toml(case)))
        assert again == case
    with pytest.raises(InputError, match="--example"):
        example_case("round")


def test_missing_and_broken_case_files(tmp_path):
    from bonesph.experiment.case import load_case

    with pytest.raises(InputError, match="does not exist"):
        load_case(tmp_path / "nope.toml")
    bad = tmp_path / "bad.toml"
    bad.write_text("[specimen\nsource = 1")
    with pytest.raises(InputError, match="not valid TOML"):
        load_case(bad)


# ---------------------------------------------------------------------- processed curve
def test_processed_curve_rezeroes_at_5_N_and_samples_every_mm():
    """F = 10 N/mm (D_raw - 0.2): F reaches 5 N at D_raw = 0.7 mm; re-zeroed, F(D) = 5 + 10 D."""
    from bonesph.analysis.curve import processed_curve

    d = np.linspace(0.0, 4.0, 401)
    f = np.maximum(0.0, 10.0 * (d - 0.2))
    p = processed_curve(d, f, zero_force_n=5.0)
    assert p["zero_at_displacement_mm"] == pytest.approx(0.7, abs=1e-9)
    got = [(q["displacement_mm"], q["force_n"]) for q in p["forces_at_mm"]]
    assert [g[0] for g in got] == [1.0, 2.0, 3.0]
    np.testing.assert_allclose([g[1] for g in got], [15.0, 25.0, 35.0], atol=1e-9)
    assert p["peak_force_n"] == pytest.approx(38.0)
    never = processed_curve(d, 0.1 * f, zero_force_n=5.0)
    assert never["zero_at_displacement_mm"] is None and never["forces_at_mm"] == []


# ---------------------------------------------------------------------- density maps
def test_deposit_conserves_mass_and_gives_unit_relative_density():
    """Cloud-in-cell on a grid of half the lattice spacing: a full lattice deposits
    exactly rho = m / dx^3 on every interior voxel, and the total mass is kept."""
    from bonesph.analysis.compaction import DensityGrid, deposit
    from bonesph.verification.setups import lattice

    dx = 0.2
    x = lattice(10, 10, 10, dx)
    m = np.full(len(x), 2.0 * dx**3)  # density 2
    grid = DensityGrid.over_box((0, 0, 0), (2.0, 2.0, 2.0), dx / 2)
    rho = deposit(x, m, grid)
    np.testing.assert_allclose(rho[1:-1, 1:-1, 1:-1], 2.0, rtol=1e-12)
    assert rho.sum() * grid.voxel_mm**3 == pytest.approx(m.sum(), rel=1e-12)


def test_masked_smoothing_keeps_a_constant_field_next_to_the_hole():
    """Normalised convolution G*(f m)/G*m reproduces a constant exactly however close to
    the masked region (plain smoothing would show a false density loss there)."""
    from bonesph.analysis.compaction import smooth_masked

    f = np.full((20, 20, 20), 0.3)
    keep = np.ones_like(f, bool)
    keep[:8, 7:13, 7:13] = False
    f[~keep] = 0.0
    out = smooth_masked(f, keep, 3.0)
    np.testing.assert_allclose(out[keep], 0.3, rtol=1e-12)
    assert np.isnan(out[~keep]).all()


def test_figure_of_merit_tells_a_bolus_from_side_compaction():
    from bonesph.analysis.compaction import DensityGrid, figure_of_merit

    grid = DensityGrid.over_box((0, 0, 0), (4.0, 4.0, 6.0), 0.1)
    z, y, x = np.meshgrid(grid.centres(2), grid.centres(1), grid.centres(0), indexing="ij")
    r = np.hypot(x - 2, y - 2)
    bolus = np.where((r < 1) & (z > 2) & (z < 3), 0.2, 0.0)
    side = np.where((r > 1) & (r < 2) & (z < 2), 0.2, 0.0)
    fb = figure_of_merit(bolus, grid, centre_xy=(2, 2), radius_mm=1.0, tip_z_mm=2.0)
    fs = figure_of_merit(side, grid, centre_xy=(2, 2), radius_mm=1.0, tip_z_mm=2.0)
    assert fb["bolus_index"] == pytest.approx(1.0) and fb["ahead_gain"] == pytest.approx(0.2)
    assert fs["bolus_index"] == pytest.approx(-1.0) and fs["ratio_ahead_to_side"] == pytest.approx(0.0)


def test_study_forces_of_several_cases_per_specimen_are_their_median(tmp_path):
    """A study whose cases share a specimen (seeds, or variants such as rates) writes one
    predicted row per specimen, tip and mm, the median over the cases that reach that mm
    (here: 10, 30, 20 -> 20; a mm only one case reaches keeps its value), and every case's
    own rows in case_forces.csv."""
    from bonesph.analysis.agreement import read_forces
    from bonesph.experiment.study import case_rows, predicted_rows, write_case_forces

    cases = [(f"s1-{k}", 1, {"indenter": {"tip": "flat"}}) for k in "abc"] + [("s4", 4, {"indenter": {"tip": "cone"}})]
    curves = {"s1-a": [10.0, 1.0], "s1-b": [30.0], "s1-c": [20.0, 3.0], "s4": [7.0]}
    summaries = {n: {"forces_at_mm": [{"displacement_mm": d + 1, "force_n": f} for d, f in enumerate(fs)]}
                 for n, fs in curves.items()}
    rows = predicted_rows(cases, summaries)
    assert rows == [(1, "flat", 1, 20.0), (1, "flat", 2, 2.0), (4, "sharp", 1, 7.0)]
    write_case_forces(tmp_path / "case_forces.csv", case_rows(cases, summaries), "test")
    lines = (tmp_path / "case_forces.csv").read_text().splitlines()
    assert lines[1] == "case,specimen,tip,displacement_mm,force_N" and len(lines) == 2 + 6
    from bonesph.analysis.agreement import write_forces

    write_forces(tmp_path / "p.csv", rows)  # one row per specimen and mm: it reads back
    assert len(read_forces(tmp_path / "p.csv").specimen) == 3


def test_prediction_bands_are_percentiles_over_the_seeds(tmp_path):
    """predicted_bands.csv: numpy's linear percentiles of the seeds' forces, per mm (five
    forces 10..50: p05 = 10 + 0.05 x 4 x 10 = 12, median 30, p95 = 48), and the count of
    seeds that reach it; the report's curve band is the same statistic of whole curves on
    a common grid."""
    from bonesph.analysis.report import curve_band
    from bonesph.experiment.study import band_rows, write_bands

    cases = [(f"s1-seed{k}", 1, {"indenter": {"tip": "flat"}}) for k in range(5)]
    summaries = {f"s1-seed{k}": {"forces_at_mm": [{"displacement_mm": 1.0, "force_n": 10.0 * (k + 1)}]
                                 + ([{"displacement_mm": 2.0, "force_n": 5.0}] if k == 0 else [])}
                 for k in range(5)}
    rows = band_rows(cases, summaries)
    assert rows[0] == (1, "flat", 1.0, pytest.approx(12.0), 30.0, pytest.approx(48.0), 5)
    assert rows[1] == (1, "flat", 2.0, 5.0, 5.0, 5.0, 1)
    write_bands(tmp_path / "b.csv", rows, "test")
    assert (tmp_path / "b.csv").read_text().splitlines()[2] == "1,flat,1,12,30,48,5"
    d = np.linspace(0.0, 2.0, 21)
    grid, p05, med, p95 = curve_band([(d, k * d) for k in (1.0, 2.0, 3.0, 4.0, 5.0)], step_mm=0.5)
    np.testing.assert_allclose(grid, [0.0, 0.5, 1.0, 1.5, 2.0])
    np.testing.assert_allclose(med, 3.0 * grid)
    np.testing.assert_allclose(p05, 1.2 * grid)
    np.testing.assert_allclose(p95, 4.8 * grid)


def _dense_specimen(n=12, dx=0.25, phi=1.0):
    from bonesph.specimen.model import Specimen

    ijk = np.stack(np.meshgrid(*(np.arange(n),) * 3, indexing="ij"), axis=-1).reshape(-1, 3).astype(np.int32)
    return Specimen(positions=(ijk + 0.5) * dx, volumes=np.full(len(ijk), dx**3), material_ids=np.zeros(len(ijk), np.uint8),
                    bone_fraction=np.full(len(ijk), phi, np.float32), lattice_index=ijk, spacing_mm=(dx, dx, dx),
                    bone_box_mm=((0.0, 0.0, 0.0), (n * dx,) * 3))


def test_compression_of_a_dense_cube_gives_the_material_modulus_and_yield_stress():
    """A dense cube between frictionless platens is in uniaxial stress: E_app = E and the
    0.2 % offset yield stress = f_y of the (softened) von Mises law, up to the corrected
    kernel's free-surface error, which is stiff and decays as 1/n with n particles across
    (measured at n = 8, 12, 16: E_app / E - 1 = 0.98/n, 1.00/n, 1.06/n; sigma_y / f_y - 1 =
    0.42/n, 0.41/n, 0.42/n). So at n = 10: 0 < E_app / E - 1 < 1.5/n and |sigma_y / f_y - 1|
    < 0.7/n. A partial-volume cube of phi = 0.5 with k = 2 is the same material times 1/4
    (within 2 %: the same quasi-static curve sampled at other steps, since its wave speed
    and so its step differ)."""
    from bonesph.experiment.case import parse_case
    from bonesph.experiment.compression import compress_cube

    bone = {"youngs_modulus_mpa": 300.0, "yield_stress_mpa": 3.0, "residual_stress_mpa": 1.0}
    case = parse_case({"materials": {"bone": bone}, "specimen": {"specimen_row": 1}}, source="test")
    n = 10
    res = compress_cube(case, _dense_specimen(n=n), size_mm=2.5, strain_end=0.025)
    assert 0 < res.modulus_mpa / 300.0 - 1 < 1.5 / n
    assert abs(res.yield_stress_mpa / 3.0 - 1) < 0.7 / n
    assert res.yield_strain == pytest.approx(3.0 / res.modulus_mpa + 0.002, rel=0.05)
    assert res.bv_tv == pytest.approx(1.0)
    partial = parse_case({"materials": {"bone": bone}, "specimen": {"specimen_row": 1, "fill_rule": "partial",
                                                                    "partial_exponent": 2.0}}, source="test")
    quarter = compress_cube(partial, _dense_specimen(n=n, phi=0.5), size_mm=2.5, strain_end=0.025)
    assert quarter.modulus_mpa == pytest.approx(res.modulus_mpa / 4, rel=0.02)
    assert quarter.yield_stress_mpa == pytest.approx(res.yield_stress_mpa / 4, rel=0.02)
    assert quarter.bv_tv == pytest.approx(0.5)


def test_a_study_case_on_its_built_specimen_keeps_the_run_time_specimen_keys():
    """A study runs each case on the specimen file it built: the pooling keys go (they are
    in the file), the jacket and the fill rule stay (the run reads them). A case that
    lost fill_rule = 'partial' here ran as full-bone particles."""
    from bonesph.experiment.case import parse_case
    from bonesph.experiment.study import case_on_file

    case = {"specimen": {"specimen_row": 1, "pool": 8, "fill_fraction": 0.2, "fill_rule": "partial",
                         "partial_exponent": 2.5, "jacket": "wall", "seed": 3}}
    c = case_on_file(case, "/x/s.h5")
    assert c["specimen"] == {"source": "file", "path": "/x/s.h5", "fill_rule": "partial", "partial_exponent": 2.5,
                             "jacket": "wall"}
    assert parse_case(c, source="test").specimen.fill_rule == "partial"
    assert case["specimen"]["pool"] == 8  # the study's own dict is untouched


def test_the_study_table_ships_with_the_package(shared_data):
    """The six specimens' published morphometry is package data (an installed bonesph needs
    no ../shared): the same rows as ../shared/data/specimens.csv, and the default of
    every --specimen / specimen_row lookup."""
    from bonesph.cli import default_specimens_csv
    from bonesph.data import specimens_csv
    from bonesph.experiment.case import SHARED_SPECIMENS_CSV

    def rows(p):
        return [ln for ln in p.read_text().splitlines() if ln and not ln.startswith("#")]

    assert rows(specimens_csv()) == rows(shared_data / "specimens.csv")
    assert default_specimens_csv() == specimens_csv() == SHARED_SPECIMENS_CSV


@pytest.mark.parametrize("fmt", ["gif", "mp4"])
def test_the_compaction_video_has_a_frame_per_depth_with_its_force(tmp_path, fmt):
    """write_video: one frame per saved slice, at VIDEO_FPS, as MP4 (H.264) when an ffmpeg
    is there, else GIF; read back, the frame count and rate are the ones written."""
    from bonesph.experiment.figures import VIDEO_FPS, ffmpeg_executable, write_video

    if fmt == "mp4" and ffmpeg_executable() is None:
        pytest.skip("no ffmpeg (pip install 'bonesph[video]')")
    frames = [np.full((20, 16), 0.1 * k) for k in range(5)]
    out = write_video(tmp_path / "v", frames, [0.5 * k for k in range(5)], (0.0, 4.0, 0.0, 5.0), title="t",
                      forces=[float(k) for k in range(5)], fmt=fmt)
    assert out == tmp_path / f"v.{fmt}" and out.stat().st_size > 0
    if fmt == "gif":
        from PIL import Image

        im = Image.open(out)
        assert im.n_frames == 5 and im.info["duration"] == 1000 // VIDEO_FPS
    else:
        import subprocess

        probe = subprocess.run([ffmpeg_executable(), "-i", str(out), "-map", "0:v:0", "-f", "null", "-"],
                               capture_output=True, text=True)
        import re

        assert int(re.findall(r"frame=\s*(\d+)", probe.stderr)[-1]) == 5
        assert f"{VIDEO_FPS} fps" in probe.stderr


def test_bonded_jacket_holds_the_side_face_layer_still():
    """jacket = 'bonded': the bone's side-face layer (within one spacing of x or y = 0 or
    L) is fixed in all three directions (glued to a rigid jacket), the bottom stays fixed;
    the frictionless 'wall' holds only the normal component of the same layer."""
    from bonesph.experiment.assemble import build_experiment
    from bonesph.experiment.case import parse_case

    spec = _dense_specimen(n=8, dx=0.5)
    x = spec.positions
    face = (x[:, 0] < 0.5) | (x[:, 0] > 3.5) | (x[:, 1] < 0.5) | (x[:, 1] > 3.5)
    bottom = x[:, 2] > 3.5
    for jacket in ("bonded", "wall"):
        case = parse_case({"specimen": {"specimen_row": 1, "jacket": jacket}, "indenter": {"diameter_mm": 2.0},
                           "loading": {"depth_mm": 1.0}}, source="test")
        exp = build_experiment(case, spec)
        m = exp.model
        orig = m.original_index
        fixed = np.zeros(m.n, bool)
        fixed[m.loading.fixed] = True
        roller = np.zeros(m.n, bool)
        roller[m.loading.roller] = True
        if jacket == "bonded":
            assert np.array_equal(fixed, (face | bottom)[orig]) and not roller.any()
        else:
            assert np.array_equal(fixed, bottom[orig]) and np.array_equal(roller, face[orig])


def test_a_run_on_a_specimen_file_resumes_across_pooling_defaults():
    """Resuming compares the case with the run's case.toml; for a specimen read from a file
    the pooling keys are in the file, so a case.toml written with another default fill
    fraction still resumes, while a changed jacket or fill rule does not."""
    from bonesph.experiment.case import parse_case
    from bonesph.experiment.run import _what_the_run_reads

    base = {"specimen": {"source": "file", "path": "/x/s.h5", "jacket": "wall", "fill_rule": "partial"}}
    old = parse_case({"specimen": {**base["specimen"], "fill_fraction": 0.5, "pool": 8}}, source="old")
    new = parse_case(base, source="new")
    assert _what_the_run_reads(old) == _what_the_run_reads(new)
    for change in ({"jacket": "bonded"}, {"fill_rule": "study"}):
        other = parse_case({"specimen": {**base["specimen"], **change}}, source="other")
        assert _what_the_run_reads(other) != _what_the_run_reads(new)


def test_a_calibration_trial_runs_its_own_parameters_when_the_study_names_a_material_file(tmp_path):
    """A material file takes precedence over an inline [materials.bone] (bone_section), so a
    trial of a study that names one must drop the file: else every trial would run the file's
    bone and the search would compare identical runs. The start is the file's bone too."""
    from bonesph.experiment.bone_model import bone_section
    from bonesph.experiment.calibrate import _bone_defaults, _trial_case
    from bonesph.experiment.case import parse_case

    mat = tmp_path / "m.toml"
    mat.write_text('[materials.bone]\nmodel = "softened_von_mises"\nyoungs_modulus_mpa = 2000.0\n'
                   'yield_stress_mpa = 30.0\nfracture_strain = 0.4\nresidual_stress_mpa = 3.0\n')
    case = {"name": "c", "specimen": {"bv_tv": 0.2, "tb_th_mm": 0.2, "tb_sp_mm": 0.5},
            "materials": {"file": str(mat)}}
    base = _bone_defaults(case)
    assert base == {"E": 2000.0, "f_y": 30.0, "eps_f": 0.4, "f_r": 3.0}
    trial = _trial_case(case, {"E": 1234.0, "f_y": 12.0, "eps_f": 0.3, "f_r": 1.5})
    bone = bone_section(parse_case(trial))
    assert (bone.youngs_modulus_mpa, bone.yield_stress_mpa, bone.fracture_strain,
            bone.residual_stress_mpa) == (1234.0, 12.0, 0.3, 1.5)
    assert "file" not in trial["materials"] and case["materials"] == {"file": str(mat)}  # the study's is untouched


def test_a_material_file_beside_a_different_inline_bone_table_is_refused(tmp_path):
    """The file replaces the table; a table that says otherwise is an error, while the
    record a run writes (the file's bone inline beside the file) reads back as the same case."""
    from bonesph.experiment.bone_model import bone_section
    from bonesph.experiment.case import parse_case, resolved_toml

    mat = tmp_path / "m.toml"
    mat.write_text('[materials.bone]\nyoungs_modulus_mpa = 2000.0\nyield_stress_mpa = 30.0\n')
    with pytest.raises(InputError, match="give one of them"):
        parse_case({"name": "c", "materials": {"file": str(mat), "bone": {"yield_stress_mpa": 9.0}}})
    case = parse_case({"name": "c", "materials": {"file": str(mat)}})
    text = resolved_toml(case)
    assert "youngs_modulus_mpa = 2000.0" in text  # the record shows the bone that runs
    again = parse_case(tomllib.loads(text))
    assert again == case.model_copy(update={"materials": again.materials}) and bone_section(again) == bone_section(case)
    assert bone_section(again).yield_stress_mpa == 30.0
    # a resumed run compares the bone that runs: the new record, and an old one (the file
    # beside the default table), both match the case as given
    from bonesph.experiment.run import _what_the_run_reads

    old = parse_case({"name": "c", "materials": {"file": str(mat), "bone": {}}})
    assert _what_the_run_reads(again) == _what_the_run_reads(case) == _what_the_run_reads(old)


def test_the_calibrated_material_ships_with_the_package_and_the_demo_uses_it():
    """The packaged material is the validation's calibration result (the same bone), and
    the demo's cases run it with the calibrated model's specimen keys."""
    from pathlib import Path

    from bonesph.data import fitted_material
    from bonesph.experiment.bone_model import bone_section, material_file_bone
    from bonesph.experiment.demo import CALIBRATED_MODEL, demo_case

    committed = Path(__file__).resolve().parents[2] / "validation" / "fitted_material_twins.toml"
    assert material_file_bone(str(fitted_material())) == material_file_bone(str(committed))
    case = demo_case("flat")
    assert bone_section(case) == material_file_bone(str(fitted_material()))
    assert {k: getattr(case.specimen, k) for k in CALIBRATED_MODEL} == CALIBRATED_MODEL


def test_crack_band_sets_the_fracture_strain_of_the_spacing_and_refuses_what_it_cannot_scale():
    from bonesph.experiment.case import parse_case
    from bonesph.experiment.material_params import bone_params

    bone = {"youngs_modulus_mpa": 3000.0, "yield_stress_mpa": 50.0, "fracture_strain": 0.3,
            "residual_stress_mpa": 5.0, "crack_band_mm": 0.277}
    sec = parse_case({"name": "c", "materials": {"bone": bone}}).materials.bone
    k_f = 0.3 - 5.0 / 3000.0
    assert bone_params(sec)[1].fracture_strain == 0.3  # no spacing: the table's own
    assert bone_params(sec, spacing_mm=0.277)[1].fracture_strain == pytest.approx(0.3, rel=1e-14)
    assert bone_params(sec, spacing_mm=0.1385)[1].fracture_strain == pytest.approx(5.0 / 3000.0 + 2 * k_f)
    with pytest.raises(InputError, match="crack_band_mm"):
        parse_case({"name": "c", "materials": {"bone": {**bone, "crack_band_mm": -1.0}}})
    with pytest.raises(InputError, match="give no curve"):
        parse_case({"name": "c", "materials": {"bone": {**bone, "curve": [[50.0 / 3000.0, 50.0], [0.3, 5.0]]}}})
    # far coarser particles than the band: the softening would snap back (3 G + H <= 0)
    with pytest.raises(InputError, match="nearer the particle spacing"):
        bone_params(parse_case({"name": "c", "materials": {"bone": {**bone, "crack_band_mm": 1e-4}}}).materials.bone,
                    spacing_mm=0.3)


def test_confined_compression_of_a_dense_cube_gives_the_constrained_modulus_and_yield():
    """With the side faces on rollers a dense cube is in uniaxial strain: the slope is the
    constrained modulus M = E (1 - nu) / ((1 + nu) (1 - 2 nu)) (1.35 E at nu = 0.3), and von
    Mises yields at sigma_z = f_y (1 - nu) / (1 - 2 nu) (q = sigma_z - sigma_x with sigma_x =
    nu / (1 - nu) sigma_z), 1.75 f_y. Past it the curve keeps rising with the bulk modulus
    K = E / (3 (1 - 2 nu)) (pressure does not yield von Mises: no plateau; the softening's
    slope, -4 MPa per unit plastic strain here, is negligible), so the 0.2 % offset line
    sigma = M (eps - 0.002) meets sigma = s_y + K (eps - s_y / M) at
    eps* = (s_y (1 - K / M) + 0.002 M) / (M - K). Tolerances: the unconfined test's
    free-surface error (1.5/n on the modulus, 0.7/n on the yield point)."""
    from bonesph.experiment.case import parse_case
    from bonesph.experiment.compression import compress_cube

    e, nu, fy = 300.0, 0.3, 3.0
    bone = {"youngs_modulus_mpa": e, "poisson_ratio": nu, "yield_stress_mpa": fy, "residual_stress_mpa": 1.0}
    case = parse_case({"materials": {"bone": bone}, "specimen": {"specimen_row": 1}}, source="test")
    n = 10
    res = compress_cube(case, _dense_specimen(n=n), size_mm=2.5, strain_end=0.03, confined=True)
    m = e * (1 - nu) / ((1 + nu) * (1 - 2 * nu))
    assert res.confined
    assert abs(res.modulus_mpa / m - 1) < 1.5 / n
    s_y = fy * (1 - nu) / (1 - 2 * nu)
    k = e / (3 * (1 - 2 * nu))
    eps_star = (s_y * (1 - k / m) + 0.002 * m) / (m - k)
    assert abs(res.yield_stress_mpa / (m * (eps_star - 0.002)) - 1) < 0.7 / n


def test_a_calibration_scores_each_specimens_seed_median(tmp_path):
    """Several curves of one specimen (microstructure seeds) are scored as their median at
    every mm (what the study's predicted_forces.csv holds and bonesph stats scores), not as
    separate predictions; one curve is scored as itself; a mm no curve reaches counts 100 %."""
    from bonesph.analysis.agreement import read_forces
    from bonesph.experiment.calibrate import _score

    path = tmp_path / "m.csv"
    path.write_text("specimen,tip,displacement_mm,force_N\n1,flat,1,10\n1,flat,2,20\n1,flat,3,30\n")
    measured = read_forces(path)
    d = np.linspace(0.0, 4.0, 401)

    def curve(c):  # 5 N at d = 0.5 (the re-zeroing point), then c N per mm
        return 5.0 + c * (d - 0.5)

    # re-zeroed at 1 / 2 / 3 mm: 5 + c, 5 + 2c, 5 + 3c; the median of c = 3, 5, 9 is c = 5
    seeds = [(1, d, curve(c)) for c in (3.0, 9.0, 5.0)]
    errs_median = [abs(5 + 5 * j - 10 * j) / (10 * j) for j in (1, 2, 3)]
    assert _score(1.0, seeds, measured, 5.0) == pytest.approx(100 * np.mean(errs_median), rel=1e-9)
    assert _score(1.0, [seeds[2]], measured, 5.0) == pytest.approx(100 * np.mean(errs_median), rel=1e-9)
    short = d <= 2.6  # reaches 1 and 2 mm after the re-zeroing, not 3
    errs_short = [abs(5 + 5 * j - 10 * j) / (10 * j) for j in (1, 2)] + [1.0]
    assert _score(1.0, [(1, d[short], curve(5.0)[short])], measured, 5.0) == pytest.approx(
        100 * np.mean(errs_short), rel=1e-9)

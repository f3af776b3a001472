"""The sheet models (perforated, nodal) and the fabric of synthetic bone; the twin of a scan.

Blocks of 2.4-3 mm at 0.04 mm (60^3-75^3 voxels): the fit runs on the block itself.
"""

from __future__ import annotations

import json
import subprocess
import sys
import warnings

import numpy as np
import pytest

from bonesph.errors import InputError
from bonesph.specimen.synthetic import (
    BALANCED_FABRIC_FACTOR, DA_TOLERANCE, MECHANICAL_FABRIC_FACTOR, BoneTargets, _white_spectrum, gaussian_field, generate, perforated_cut,
    sheet_weight, stretch_matrix, targets_like)

VOXEL = 0.04
TARGETS = dict(bv_tv=0.22, tb_th_mm=0.14, tb_sp_mm=0.42)


def bonesph(*args):
    return subprocess.run([sys.executable, "-m", "bonesph", *map(str, args)], capture_output=True, text=True,
                          timeout=300)


def test_general_stretch_reduces_to_the_axis_aligned_one():
    """|A k| evaluated with the full quadratic form equals the per-axis product when A is
    diagonal: the general path (taken for any off-diagonal term, here 1e-9) agrees with the
    diagonal path to float32 rounding of k^2 (relative 1e-6 on |k|; the field is a sum
    of ~1e5 modes of unit variance, so 1e-4 of its standard deviation)."""
    shape = (32, 32, 32)
    white = _white_spectrum(shape, 5, 0)
    a = stretch_matrix(anisotropy=1.7)
    b = a.copy()
    b[0, 1] = b[1, 0] = 1e-9
    fa = gaussian_field(white, shape, 0.05, 0.5, stretch=a)
    fb = gaussian_field(white, shape, 0.05, 0.5, stretch=b)
    assert np.max(np.abs(fa - fb)) < 1e-4 * fa.std()


def test_stretch_along_a_rotated_axis_is_the_rotated_field():
    """A stretch along x is a stretch along z with the axes exchanged: with the white noise
    transposed the same way, the two fields agree to float32 rounding."""
    shape = (40, 40, 40)
    rng = np.random.default_rng(2)
    import scipy.fft as sfft

    w = rng.standard_normal(shape).astype(np.float32)
    fz = gaussian_field(sfft.rfftn(w), shape, 0.05, 0.5, stretch=stretch_matrix(anisotropy=2.0))
    ax = stretch_matrix(fabric=(2.0, 1.0, 1.0), directions=np.eye(3))  # a = 2 along x
    fx = gaussian_field(sfft.rfftn(np.ascontiguousarray(w.transpose(2, 1, 0))), shape, 0.05, 0.5, stretch=ax)
    assert np.max(np.abs(fx - fz.transpose(2, 1, 0))) < 1e-4 * fz.std()


def test_perforated_cut_hits_bv_tv_exactly_and_keeps_out_of_the_holes():
    rng = np.random.default_rng(0)
    f1 = rng.standard_normal((30, 30, 30)).astype(np.float32)
    f2 = rng.standard_normal((30, 30, 30)).astype(np.float32)
    mask, u, v = perforated_cut(f1, f2, 0.2, 0.3)
    assert mask.sum() == round(0.2 * mask.size)  # order statistics: exact to the voxel
    assert not np.any(mask & (f2 >= v * f2.std()))  # no bone where the holes are
    assert np.mean(f2 >= v * f2.std()) == pytest.approx(0.3, abs=1e-3)


def test_sheet_weight_against_its_formula():
    """f = sin(k x) on a periodic grid: the central difference is 2 cos(k x) sin(k h)
    exactly, so |grad f|^2 / <|grad f|^2> = 2 cos^2(k x) (the grid mean of cos^2 is 1/2
    for more than two points per period), and the sheets' normal is x. With the main
    direction z (normal to it: a longitudinal sheet) w = (1 + beta) (2 cos^2)^(p/2); with
    the main direction x (a transverse sheet) the beta term vanishes. float32: 1e-5."""
    n = 40
    x = (np.arange(n) + 0.3) / n
    f = np.broadcast_to(np.sin(2 * np.pi * x)[None, None, :], (8, 8, n)).astype(np.float32)
    c2 = 2.0 * np.cos(2 * np.pi * x) ** 2
    keep = c2 > 0.02  # away from the field's flat extrema, where the gradient vanishes
    for main, factor in (((0.0, 0.0, 1.0), 1.6), ((1.0, 0.0, 0.0), 1.0)):
        w = sheet_weight(f, main, beta=0.6, node_exponent=-0.25)[0, 0]
        assert np.allclose(w[keep], factor * c2[keep] ** -0.125, rtol=1e-5)
    assert np.array_equal(sheet_weight(f, (0.0, 0.0, 1.0)), np.ones_like(f))


@pytest.fixture(scope="module")
def oblique():
    """DA 0.45 with the main direction along (1, 1, 0)/sqrt(2), in a 3 mm cube, the
    nodal model with the MIL DA matched."""
    t = BoneTargets(**TARGETS, da=0.45, main_direction=(1.0, 1.0, 0.0))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return t, generate(t, size_mm=(3.0, 3.0, 3.0), voxel_size_mm=VOXEL, seed=1, fabric="mil")


def test_balanced_match_is_the_nodal_default(oblique):
    """The nodal model's default 'balanced' match stretches BALANCED_FABRIC_FACTOR times
    the MIL-matched exponent: DA above the MIL-matched block's, within the generator's
    0.05 of the target (on femoral cubes +0.023 median), the lengths still met."""
    t, mil = oblique
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        r = generate(t, size_mm=(3.0, 3.0, 3.0), voxel_size_mm=VOXEL, seed=1)
    assert r.knobs["model"] == "nodal" and r.knobs["fabric_match"] == "balanced"
    assert r.knobs["fabric_exponent"] == pytest.approx(BALANCED_FABRIC_FACTOR * r.knobs["mil_fabric_exponent"])
    assert r.measured.da > mil.measured.da
    assert abs(r.measured.da - t.da) <= 0.05
    assert r.measured.tb_th_mm == pytest.approx(t.tb_th_mm, rel=0.05)


def test_stiffness_fabric_match_stretches_further(oblique):
    """The perforated model's 'stiffness' match multiplies the MIL-matched exponent by
    MECHANICAL_FABRIC_FACTOR: a stronger stretch, so a larger DA than the target, with
    the lengths still met."""
    t, mil = oblique
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        r = generate(t, size_mm=(3.0, 3.0, 3.0), voxel_size_mm=VOXEL, seed=1, model="perforated")
    assert r.knobs["fabric_match"] == "stiffness" and r.knobs["model"] == "perforated"
    assert r.knobs["fabric_exponent"] == pytest.approx(MECHANICAL_FABRIC_FACTOR * r.knobs["mil_fabric_exponent"])
    assert r.measured.da > mil.measured.da + 0.05
    assert r.measured.tb_th_mm == pytest.approx(t.tb_th_mm, rel=0.05)
    assert r.measured.tb_sp_mm == pytest.approx(t.tb_sp_mm, rel=0.05)


def test_fabric_target_met_with_its_main_direction(oblique):
    t, r = oblique
    m = r.measured
    assert r.knobs["model"] == "nodal" and r.knobs["fabric_match"] == "mil"
    assert abs(m.bv_tv - t.bv_tv) < 0.005
    # the fit runs on the block itself: lengths within the 3 % refit tolerance, DA within the search's 0.02
    assert m.tb_th_mm == pytest.approx(t.tb_th_mm, rel=0.05)
    assert m.tb_sp_mm == pytest.approx(t.tb_sp_mm, rel=0.05)
    assert abs(m.da - t.da) <= DA_TOLERANCE + 1e-9
    main = np.array(m.fabric_eigenvectors[0])
    # an isotropic block's "main direction" is random; at DA 0.45 it is the asked one within ~15 degrees
    assert abs(main @ np.array([1.0, 1.0, 0.0]) / np.sqrt(2.0)) > np.cos(np.radians(15))
    assert r.volume.metadata["largest_bone_cluster_fraction"] > 0.9  # perforated sheets stay one piece


def test_same_seed_same_twin(oblique):
    t, r = oblique
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        again = generate(t, size_mm=(3.0, 3.0, 3.0), voxel_size_mm=VOXEL, seed=1, fabric="mil")
    assert np.array_equal(again.volume.data, r.volume.data)


def test_specimen_da_is_the_femoral_fit():
    """DA(BV/TV) of the 128 femoral cube images (benchmarks/results/fabric_fit.md): nearly flat at ~0.54."""
    from bonesph.specimen.synthetic import DA_FIT, specimen_da

    assert specimen_da(0.2) == pytest.approx(DA_FIT[0] + 0.2 * DA_FIT[1])
    assert 0.45 < specimen_da(0.1) < 0.65 and 0.45 < specimen_da(0.4) < 0.65


def test_targets_like_copies_the_fabric(oblique):
    _, r = oblique
    t = targets_like(r.measured)
    assert t.da == pytest.approx(r.measured.da)
    assert np.allclose(t.fabric()[1][0], r.measured.fabric_eigenvectors[0])
    assert t.conn_d_per_mm3 == pytest.approx(r.measured.conn_d_per_mm3)
    assert targets_like(r.measured, conn_d=False).conn_d_per_mm3 is None


def test_nodal_model_meets_a_reachable_conn_d(oblique):
    """A Conn.D the model makes at another of its hole sizes (the oblique block's own,
    times 1.3: between the sizes' Conn.D) is met within the generator's 20 %: the search
    walks the hole sizes until one lands within 10 %, or keeps the nearest, and on a
    3 mm block neighbouring sizes differ in Conn.D by ~20-40 %."""
    t0, r0 = oblique
    goal = 1.3 * r0.measured.conn_d_per_mm3
    t = BoneTargets(**TARGETS, da=0.45, main_direction=(1.0, 1.0, 0.0), conn_d_per_mm3=goal)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        r = generate(t, size_mm=(3.0, 3.0, 3.0), voxel_size_mm=VOXEL, seed=1, fabric="mil")
    assert r.measured.conn_d_per_mm3 == pytest.approx(goal, rel=0.2)
    assert abs(r.measured.da - t.da) <= DA_TOLERANCE + 0.01  # the DA search is redone after the hole choice
    assert r.measured.tb_th_mm == pytest.approx(t.tb_th_mm, rel=0.05)


@pytest.mark.parametrize("kw, words", [
    (dict(da=0.95), r"outside \[0, 0.9\]"),
    (dict(da=0.3, anisotropy=2.0), "both an anisotropy"),
    (dict(conn_d_per_mm3=-4.0), "not positive"),
    (dict(da=0.3, main_direction=(0.0, 0.0, 0.0)), "not a vector"),
    (dict(fabric_eigenvalues=(0.2, 0.3, -0.5), fabric_eigenvectors=np.eye(3)), "positive"),
])
def test_bad_architecture_targets_name_the_limit(kw, words):
    with pytest.raises(InputError, match=words) as exc:
        BoneTargets(**TARGETS, **kw)
    assert exc.value.fix


def test_conn_d_target_needs_the_perforated_model():
    with pytest.raises(InputError, match="perforated"):
        generate(BoneTargets(**TARGETS, conn_d_per_mm3=20.0), size_mm=(3, 3, 3), voxel_size_mm=VOXEL, model="two-cut")


# --------------------------------------------------------------------------- the command line


def _scan_volume(oblique) -> np.ndarray:
    """A greyscale 'scan' (uint8, marrow 20, bone 180) of the oblique block's 60^3 corner."""
    return np.where(oblique[1].volume.data[:60, :60, :60], 180, 20).astype(np.uint8)


def _write(fmt: str, grey: np.ndarray, tmp_path):
    if fmt == "nrrd":
        import SimpleITK as sitk

        img = sitk.GetImageFromArray(grey)
        img.SetSpacing((VOXEL,) * 3)
        p = tmp_path / "scan.nrrd"
        sitk.WriteImage(img, str(p))
        return p, []
    if fmt == "tiff":
        import tifffile

        folder = tmp_path / "slices"
        folder.mkdir()
        for k, sl in enumerate(grey):
            tifffile.imwrite(folder / f"s{k:03d}.tif", sl)
        return folder, ["--voxel-size", VOXEL]
    from scipy.io import savemat

    p = tmp_path / "scan.mat"
    savemat(p, {"f": grey})
    return p, ["--voxel-size", VOXEL, "--variable", "f"]


# NRRD in the default run; the TIFF stack and the .mat cube (same code after reading) in the slow set
@pytest.mark.parametrize("fmt", ["nrrd", pytest.param("tiff", marks=pytest.mark.slow),
                                 pytest.param("mat", marks=pytest.mark.slow)])
def test_twin_of_a_scan_from_every_format(fmt, oblique, tmp_path):
    grey = _scan_volume(oblique)
    path, extra = _write(fmt, grey, tmp_path)
    twin, out = tmp_path / "twin.nrrd", tmp_path / "twin.h5"
    r = bonesph("specimen", "synthetic", "--like", path, *extra, "--threshold", 100, "--seed", 2, "--fabric", "mil",
                "--volume-out", twin, "--out", out, "--pool", 3, "--resin-mm", 0)
    assert r.returncode == 0, r.stderr
    import SimpleITK as sitk

    img = sitk.ReadImage(str(twin))
    arr = sitk.GetArrayFromImage(img)
    assert arr.dtype == np.uint8 and set(np.unique(arr)) == {0, 255}
    assert arr.shape == grey.shape  # same size and voxel as the scan
    assert img.GetSpacing() == pytest.approx((VOXEL,) * 3)
    mt = json.loads(bonesph("morphometry", twin, "--threshold", 128, "--json").stdout)
    ms = json.loads(bonesph("morphometry", path, *extra, "--threshold", 100, "--json").stdout)
    assert mt["bv_tv"] == pytest.approx(ms["bv_tv"], abs=0.005)
    assert mt["tb_th_mm"] == pytest.approx(ms["tb_th_mm"], rel=0.1)
    assert mt["tb_sp_mm"] == pytest.approx(ms["tb_sp_mm"], rel=0.1)
    assert abs(mt["da"] - ms["da"]) <= 0.05
    info = json.loads(bonesph("specimen", "info", out, "--json").stdout)
    assert info["provenance"]["twin_of"]["voxel_size_mm"] == pytest.approx(VOXEL)


def test_specimen_row_gets_the_default_fabric(tmp_path):
    from pathlib import Path

    from bonesph.specimen.synthetic import specimen_da

    table = Path(__file__).resolve().parents[2].parent / "shared" / "data" / "specimens.csv"
    if not table.exists():
        pytest.skip("needs ../shared/data/specimens.csv")
    out = tmp_path / "s1.h5"
    r = bonesph("specimen", "synthetic", "--specimen", 1, "--size", 2.5, 2.5, 2.5, "--voxel-size", 0.05,
                "--pool", 2, "--resin-mm", 0, "--out", out)
    assert r.returncode == 0, r.stderr
    prov = json.loads(bonesph("specimen", "info", out, "--json").stdout)["provenance"]
    assert prov["targets"]["da"] == pytest.approx(specimen_da(prov["targets"]["bv_tv"]))
    assert prov["targets"]["fabric_eigenvectors"][0] == pytest.approx([0.0, 0.0, 1.0])  # main direction z
    assert prov["generator_knobs"]["model"] == "nodal"


def test_twin_bad_input_stops_with_the_limit(tmp_path):
    from scipy.io import savemat

    empty = tmp_path / "empty.mat"
    savemat(empty, {"f": np.full((40, 40, 40), 20, np.uint8)})
    r = bonesph("specimen", "synthetic", "--like", empty, "--voxel-size", 0.04, "--threshold", 100,
                "--out", tmp_path / "a.h5")
    assert r.returncode == 2 and "above the largest value" in r.stderr
    r = bonesph("specimen", "synthetic", "--like", empty, "--voxel-size", 0.04, "--window", 10, 30,
                "--out", tmp_path / "a.h5")  # all bone
    assert r.returncode == 2 and "all bone" in r.stderr
    dense = np.full((40, 40, 40), 180, np.uint8)
    dense[::8, ::8, :] = 20
    dense[:, ::8, ::8] = 20
    p = tmp_path / "dense.mat"
    savemat(p, {"f": dense})
    r = bonesph("specimen", "synthetic", "--like", p, "--voxel-size", 0.04, "--threshold", 100,
                "--out", tmp_path / "b.h5")
    assert r.returncode == 2 and "BV/TV" in r.stderr and "0.7" in r.stderr
    r = bonesph("specimen", "synthetic", "--like", p, "--voxel-size", 0.04, "--bv-tv", 0.2, "--out", tmp_path / "c.h5")
    assert r.returncode == 2 and "--like takes the targets" in r.stderr
    assert not any((tmp_path / n).exists() for n in ("a.h5", "b.h5", "c.h5"))


def test_a_case_with_da_auto_takes_the_femoral_fit_at_its_bv_tv():
    """A case's ``da = "auto"`` is what ``--specimen N`` gives: the femoral cubes' DA at the
    target BV/TV (explicit targets and a specimens table row alike); None keeps the two-level cut."""
    from bonesph.experiment.assemble import _targets
    from bonesph.experiment.case import parse_case
    from bonesph.specimen.synthetic import specimen_da

    c = parse_case({"name": "x", "specimen": {**TARGETS, "da": "auto", "pool": 4}})
    assert _targets(c).da == pytest.approx(specimen_da(TARGETS["bv_tv"]))
    assert _targets(parse_case({"name": "x", "specimen": {**TARGETS, "pool": 4}})).da is None
    with pytest.raises(InputError):
        parse_case({"name": "x", "specimen": {**TARGETS, "da": "most", "pool": 4}})


@pytest.mark.parametrize("model, expect", [(None, "perforated"), ("nodal", "nodal")])
def test_case_files_keep_the_perforated_model_unless_asked(model, expect):
    """A case file's da builds the perforated sheets of the committed studies (bit for bit
    on rerun); ``synthetic_model = "nodal"`` asks for the twins' model."""
    from bonesph.experiment.assemble import build_specimen
    from bonesph.experiment.case import parse_case

    spec = {"source": "synthetic", "bv_tv": 0.22, "tb_th_mm": 0.14, "tb_sp_mm": 0.42, "da": 0.45,
            "size_mm": [2.4, 2.4, 2.4], "voxel_size_mm": VOXEL, "pool": 3, "resin_mm": 0.0, "seed": 1}
    if model:
        spec["synthetic_model"] = model
    case = parse_case({"name": "fabric-case", "specimen": spec, "indenter": {"tip": "flat", "diameter_mm": 1.0},
                       "loading": {"depth_mm": 0.5}}, source="test")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        built = build_specimen(case)
    assert built.provenance["generator_model"] == expect

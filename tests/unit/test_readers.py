"""Tests for bonesph.io.readers: every format round-trips data, orientation and voxel size.

All files are tiny and made in tmp_path. The volume shape (8, 10, 12) is non-cubic and
the pattern 20*z + 3*y + x is asymmetric, so any axis swap or flip breaks equality.
"""

from __future__ import annotations

import gzip
from pathlib import Path

import numpy as np
import pytest
import SimpleITK as sitk

from bonesph.errors import InputError
from bonesph.io.readers import SUPPORTED_FORMATS, read_volume, write_nrrd
from bonesph.io.volume import Volume

SHAPE = (8, 10, 12)                  # (nz, ny, nx)
SPACING = (0.03, 0.02, 0.01)         # (dz, dy, dx) [mm]
SHARED = Path(__file__).parents[2] / ".." / "shared"


def pattern(dtype=np.uint8, shape=SHAPE) -> np.ndarray:
    """Asymmetric values 20*z + 3*y + x (max 178 for SHAPE, fits uint8)."""
    z, y, x = np.indices(shape)
    return (20 * z + 3 * y + x).astype(dtype)


def sitk_image(arr: np.ndarray, spacing=SPACING) -> sitk.Image:
    img = sitk.GetImageFromArray(arr)
    img.SetSpacing(tuple(reversed(spacing)))
    return img


def assert_volume(vol: Volume, expected: np.ndarray, spacing, fmt: str, source: str):
    assert vol.shape == expected.shape
    assert vol.data.dtype == expected.dtype
    np.testing.assert_array_equal(vol.data, expected)
    np.testing.assert_allclose(vol.spacing_mm, spacing, rtol=1e-6)
    assert vol.metadata["format"] == fmt
    assert vol.metadata["voxel_size_from"] == source


def raw_nrrd(path: Path, header_lines: list[str], arr: np.ndarray) -> Path:
    """An attached-header NRRD with raw little-endian data, fields given verbatim."""
    types = {np.dtype(np.uint8): "uint8", np.dtype(np.uint16): "uint16"}
    nz, ny, nx = arr.shape
    head = ["NRRD0004", f"type: {types[arr.dtype]}", "dimension: 3",
            f"sizes: {nx} {ny} {nz}", "encoding: raw", "endian: little", *header_lines]
    path.write_bytes(("\n".join(head) + "\n\n").encode() + arr.astype(arr.dtype.newbyteorder("<")).tobytes())
    return path


# --------------------------------------------------------------------------- NRRD


def test_nrrd_roundtrip_spacing_and_orientation(tmp_path):
    a = pattern(np.uint16)
    img = sitk_image(a)
    img.SetOrigin((1.0, 2.0, 3.0))
    sitk.WriteImage(img, str(tmp_path / "v.nrrd"))
    vol = read_volume(tmp_path / "v.nrrd")
    assert_volume(vol, a, SPACING, "nrrd", "header")
    assert vol.origin_mm == pytest.approx((3.0, 2.0, 1.0))
    assert vol.data[1, 0, 0] == 20 and vol.data[0, 1, 0] == 3 and vol.data[0, 0, 1] == 1


def test_nrrd_space_units_um_converted(tmp_path):
    a = pattern()
    p = raw_nrrd(tmp_path / "um.nrrd", [
        "space: right-anterior-superior",
        "space directions: (10,0,0) (0,20,0) (0,0,30)",
        'space units: "um" "um" "um"',
        "space origin: (100,0,0)",
        "comment:=a key with: colon",
    ], a)
    vol = read_volume(p)
    assert_volume(vol, a, (0.03, 0.02, 0.01), "nrrd", "header")
    assert vol.origin_mm == pytest.approx((0.0, 0.0, 0.1))


def test_nrrd_spacings_field_with_units(tmp_path):
    a = pattern()
    p = raw_nrrd(tmp_path / "s.nrrd", ["spacings: 1 2 3", 'units: "microns" "microns" "microns"'], a)
    assert_volume(read_volume(p), a, (0.003, 0.002, 0.001), "nrrd", "header")


def test_nrrd_detached_header(tmp_path):
    a = pattern()
    nz, ny, nx = a.shape
    (tmp_path / "d.raw").write_bytes(a.tobytes())
    (tmp_path / "d.nhdr").write_text(
        f"NRRD0004\ntype: uint8\ndimension: 3\nsizes: {nx} {ny} {nz}\nencoding: raw\n"
        "space dimension: 3\nspace directions: (0.01,0,0) (0,0.02,0) (0,0,0.03)\n"
        "data file: d.raw\n")
    assert_volume(read_volume(tmp_path / "d.nhdr"), a, SPACING, "nrrd", "header")


def test_nrrd_without_spacing_needs_voxel_size(tmp_path):
    a = pattern()
    p = raw_nrrd(tmp_path / "nospacing.nrrd", [], a)
    assert sitk.ReadImage(str(p)).GetSpacing() == (1.0, 1.0, 1.0)  # the trap
    with pytest.raises(InputError, match="no voxel size") as exc:
        read_volume(p)
    assert "--voxel-size" in str(exc.value) and "0.01733" in str(exc.value)
    vol = read_volume(p, voxel_size_mm=0.5)
    assert_volume(vol, a, (0.5, 0.5, 0.5), "nrrd", "user")


def test_user_voxel_size_overrides_header(tmp_path):
    a = pattern()
    sitk.WriteImage(sitk_image(a), str(tmp_path / "v.nrrd"))
    vol = read_volume(tmp_path / "v.nrrd", voxel_size_mm=(0.3, 0.2, 0.1))
    assert_volume(vol, a, (0.3, 0.2, 0.1), "nrrd", "user")
    assert vol.metadata["header_voxel_size_mm"] == pytest.approx(SPACING)


@pytest.mark.parametrize("bad", [0, -1.0, float("nan"), (1.0, 2.0), "abc", True])
def test_bad_user_voxel_size(tmp_path, bad):
    sitk.WriteImage(sitk_image(pattern()), str(tmp_path / "v.nrrd"))
    with pytest.raises(InputError, match="voxel size"):
        read_volume(tmp_path / "v.nrrd", voxel_size_mm=bad)


# --------------------------------------------------------------------------- NIfTI


def test_nifti_gz_roundtrip(tmp_path):
    a = pattern(np.int16)
    sitk.WriteImage(sitk_image(a), str(tmp_path / "v.nii.gz"))
    assert_volume(read_volume(tmp_path / "v.nii.gz"), a, SPACING, "nifti", "header")


def _nifti_with_units(tmp_path: Path, code: int, gz: bool) -> Path:
    sitk.WriteImage(sitk_image(pattern(np.int16)), str(tmp_path / "w.nii"))
    raw = bytearray((tmp_path / "w.nii").read_bytes())
    raw[123] = code | 8  # xyzt_units: spatial code + seconds
    out = tmp_path / (f"u{code}.nii.gz" if gz else f"u{code}.nii")
    out.write_bytes(gzip.compress(bytes(raw)) if gz else bytes(raw))
    return out


def test_nifti_units_micron_converted(tmp_path):
    vol = read_volume(_nifti_with_units(tmp_path, 3, gz=False))
    np.testing.assert_allclose(vol.spacing_mm, [s * 1e-3 for s in SPACING], rtol=1e-6)


def test_nifti_unknown_units_is_missing_spacing(tmp_path):
    p = _nifti_with_units(tmp_path, 0, gz=True)
    with pytest.raises(InputError, match="no voxel size"):
        read_volume(p)
    assert read_volume(p, voxel_size_mm=0.02).spacing_mm == (0.02, 0.02, 0.02)


# --------------------------------------------------------------------------- MetaImage


@pytest.mark.parametrize("ext", [".mhd", ".mha"])
def test_metaimage_roundtrip(tmp_path, ext):
    a = pattern(np.uint16)
    sitk.WriteImage(sitk_image(a), str(tmp_path / f"v{ext}"))
    assert_volume(read_volume(tmp_path / f"v{ext}"), a, SPACING, "metaimage", "header")


def test_metaimage_without_spacing(tmp_path):
    sitk.WriteImage(sitk_image(pattern()), str(tmp_path / "v.mhd"))
    hdr = tmp_path / "v.mhd"
    hdr.write_text("".join(line for line in hdr.read_text().splitlines(True)
                           if not line.startswith("ElementSpacing")))
    with pytest.raises(InputError, match="no voxel size"):
        read_volume(hdr)


# --------------------------------------------------------------------------- DICOM


def write_dicom_series(folder: Path, a: np.ndarray, spacing=SPACING, uid="1.2.826.0.1.1"):
    folder.mkdir(parents=True, exist_ok=True)
    dz, dy, dx = spacing
    writer = sitk.ImageFileWriter()
    writer.KeepOriginalImageUIDOn()
    for k in range(a.shape[0]):
        sl = sitk.GetImageFromArray(a[k])
        sl.SetSpacing((dx, dy))
        tags = {
            "0008|0060": "CT", "0020|000d": uid + ".1", "0020|000e": uid + ".2",
            "0020|0013": str(k + 1), "0020|0032": f"0\\0\\{k * dz:.6f}",
            "0020|0037": "1\\0\\0\\0\\1\\0", "0018|0050": f"{dz:.6f}",
            "0028|0030": f"{dy:.6f}\\{dx:.6f}",
        }
        for key, val in tags.items():
            sl.SetMetaData(key, val)
        # written in reverse order and named so that file order != slice order
        writer.SetFileName(str(folder / f"im{a.shape[0] - k:03d}.dcm"))
        writer.Execute(sl)


def test_dicom_series_folder_and_file(tmp_path):
    a = pattern(np.int16)
    write_dicom_series(tmp_path / "ct", a)
    vol = read_volume(tmp_path / "ct")
    assert_volume(vol, a, SPACING, "dicom", "header")
    assert vol.metadata["files"] == SHAPE[0]
    vol2 = read_volume(tmp_path / "ct" / "im003.dcm")
    np.testing.assert_array_equal(vol2.data, a)


def test_dicom_several_series(tmp_path):
    a = pattern(np.int16)
    write_dicom_series(tmp_path / "ct", a, uid="1.2.826.0.1.1")
    write_dicom_series(tmp_path / "ct2", a[:, :, ::-1].copy(), uid="1.2.826.0.1.9")
    for f in (tmp_path / "ct2").iterdir():
        f.rename(tmp_path / "ct" / ("b" + f.name))
    with pytest.raises(InputError, match="2 DICOM series") as exc:
        read_volume(tmp_path / "ct")
    assert "1.2.826.0.1.1.2" in str(exc.value) and "1.2.826.0.1.9.2" in str(exc.value)
    assert "series" in exc.value.fix
    vol = read_volume(tmp_path / "ct", series_id="1.2.826.0.1.9.2")
    np.testing.assert_array_equal(vol.data, a[:, :, ::-1])
    # naming one file picks its series
    vol = read_volume(tmp_path / "ct" / "im001.dcm")
    np.testing.assert_array_equal(vol.data, a)


# --------------------------------------------------------------------------- TIFF


def test_imagej_tiff_spacing_in_um(tmp_path):
    import tifffile

    a = pattern(np.uint16)
    p = tmp_path / "stack.tif"
    # dx = 10 um, dy = 20 um (pixels per unit), dz = 30 um
    tifffile.imwrite(p, a, imagej=True, resolution=(1 / 10, 1 / 20),
                     metadata={"spacing": 30.0, "unit": "um", "axes": "ZYX"})
    assert_volume(read_volume(p), a, SPACING, "tiff", "header")


def test_imagej_tiff_micro_sign_unit(tmp_path):
    import tifffile

    a = pattern()
    p = tmp_path / "mu.tif"
    tifffile.imwrite(p, a, imagej=True, resolution=(0.5, 0.5),
                     metadata={"spacing": 2.0, "unit": "\\u00B5m", "axes": "ZYX"})
    assert_volume(read_volume(p), a, (0.002, 0.002, 0.002), "tiff", "header")


def test_plain_tiff_needs_voxel_size(tmp_path):
    import tifffile

    a = pattern(np.uint16)
    p = tmp_path / "plain.tiff"
    tifffile.imwrite(p, a)
    with pytest.raises(InputError, match="no voxel size"):
        read_volume(p)
    assert_volume(read_volume(p, voxel_size_mm=SPACING), a, SPACING, "tiff", "user")


def test_imagej_tiff_without_slice_spacing(tmp_path):
    import tifffile

    p = tmp_path / "nospacing.tif"
    tifffile.imwrite(p, pattern(), imagej=True, resolution=(0.5, 0.5),
                     metadata={"unit": "um", "axes": "ZYX"})
    with pytest.raises(InputError, match="slice spacing missing"):
        read_volume(p)


def test_tiff_folder_natural_order(tmp_path):
    import tifffile

    a = pattern(np.uint8, shape=(12, 10, 9))
    folder = tmp_path / "slices"
    folder.mkdir()
    for k in range(a.shape[0]):  # slice2 < slice10 only in natural order
        tifffile.imwrite(folder / f"slice{k}.tif", a[k])
    (folder / "notes.txt").write_text("not an image")
    with pytest.raises(InputError, match="no voxel size"):
        read_volume(folder)
    vol = read_volume(folder, voxel_size_mm=0.01)
    assert_volume(vol, a, (0.01,) * 3, "tiff", "user")


def test_tiff_grey_rgb_reduced_and_colour_refused(tmp_path):
    import tifffile

    a = pattern()
    grey_rgb = np.repeat(a[..., None], 3, axis=-1)
    tifffile.imwrite(tmp_path / "g.tif", grey_rgb, photometric="rgb")
    vol = read_volume(tmp_path / "g.tif", voxel_size_mm=0.01)
    np.testing.assert_array_equal(vol.data, a)
    colour = grey_rgb.copy()
    colour[..., 1] += 1
    tifffile.imwrite(tmp_path / "c.tif", colour, photometric="rgb")
    with pytest.raises(InputError, match="colour"):
        read_volume(tmp_path / "c.tif", voxel_size_mm=0.01)


def test_tiff_hyperstack_refused(tmp_path):
    import tifffile

    p = tmp_path / "hs.tif"
    tifffile.imwrite(p, np.zeros((4, 2, 10, 12), np.uint8), imagej=True,
                     metadata={"axes": "ZCYX"})
    with pytest.raises(InputError, match="hyperstack"):
        read_volume(p, voxel_size_mm=0.01)


# --------------------------------------------------------------------------- SkyScan


LOG = """[System]
Scanner=Skyscan1272
[Acquisition]
Image Pixel Size (um)=  9.000000
[Reconstruction]
Reconstruction Program=NRecon
Pixel  Size (um) =17.33
Result File Type=BMP
"""


def make_skyscan(folder: Path, a: np.ndarray, log: str | None = LOG) -> None:
    folder.mkdir()
    for k in range(a.shape[0]):
        sitk.WriteImage(sitk.GetImageFromArray(a[k]), str(folder / f"bone_rec{k + 990:08d}.bmp"))
    junk = sitk.GetImageFromArray(np.full(a.shape[1:], 255, np.uint8))
    sitk.WriteImage(junk, str(folder / "bone_rec_spr.bmp"))
    sitk.WriteImage(junk, str(folder / "bone_rec.png"))
    if log is not None:
        (folder / "bone_rec.log").write_text(log, encoding="latin-1")


def test_skyscan_folder(tmp_path):
    a = pattern()
    make_skyscan(tmp_path / "rec", a)
    vol = read_volume(tmp_path / "rec")
    assert_volume(vol, a, (0.01733,) * 3, "skyscan", "log")
    assert vol.metadata["files"] == SHAPE[0]
    assert read_volume(tmp_path / "rec" / "bone_rec.log").shape == SHAPE
    with pytest.raises(InputError, match="single"):
        read_volume(tmp_path / "rec" / "bone_rec00000990.bmp")


def test_skyscan_log_without_pixel_size(tmp_path):
    a = pattern()
    make_skyscan(tmp_path / "rec", a, log="[Reconstruction]\nResult File Type=BMP\n")
    with pytest.raises(InputError, match="Pixel Size"):
        read_volume(tmp_path / "rec")
    assert_volume(read_volume(tmp_path / "rec", voxel_size_mm=0.005), a, (0.005,) * 3,
                  "skyscan", "user")


# --------------------------------------------------------------------------- MATLAB


def test_mat_v5(tmp_path):
    import scipy.io as sio

    a = pattern()
    p = tmp_path / "cube.mat"
    sio.savemat(p, {"f": a, "label": np.array([[1.0, 2.0]])})
    with pytest.raises(InputError, match="no voxel size"):
        read_volume(p)
    vol = read_volume(p, voxel_size_mm=0.02)
    assert_volume(vol, a, (0.02,) * 3, "mat", "user")
    assert vol.metadata["variable"] == "f"


def test_mat_v5_several_3d_variables(tmp_path):
    import scipy.io as sio

    a = pattern()
    p = tmp_path / "two.mat"
    sio.savemat(p, {"grey": a, "mask": a > 50})
    with pytest.raises(InputError, match="several 3-D arrays") as exc:
        read_volume(p, voxel_size_mm=0.02)
    assert "grey" in str(exc.value) and "mask" in str(exc.value)
    assert "--variable NAME" in str(exc.value)
    vol = read_volume(p, voxel_size_mm=0.02, variable="mask")
    assert vol.data.dtype == np.bool_ and vol.is_binary
    np.testing.assert_array_equal(vol.data, a > 50)
    with pytest.raises(InputError, match="no numeric variable 'nope'"):
        read_volume(p, voxel_size_mm=0.02, variable="nope")


def test_mat_v5_voxel_size_variable(tmp_path):
    import scipy.io as sio

    p = tmp_path / "sp.mat"
    sio.savemat(p, {"f": pattern(), "voxel_size_um": 17.33})
    vol = read_volume(p)
    assert_volume(vol, pattern(), (0.01733,) * 3, "mat", "header")


def test_mat_v73(tmp_path):
    import h5py

    a = pattern(np.uint16)
    p = tmp_path / "v73.mat"
    with h5py.File(p, "w", userblock_size=512) as h5:
        # MATLAB stores column-major, so h5py sees the array transposed
        ds = h5.create_dataset("vol", data=a.T)
        ds.attrs["MATLAB_class"] = np.bytes_("uint16")
        h5.create_dataset("#refs#/x", data=np.zeros(2))
    with open(p, "r+b") as fh:
        fh.write(b"MATLAB 7.3 MAT-file, Platform: GLNXA64".ljust(116))
    vol = read_volume(p, voxel_size_mm=SPACING)
    assert_volume(vol, a, SPACING, "mat", "user")
    assert vol.data.flags.c_contiguous


# --------------------------------------------------------------------------- NumPy, errors


def test_npy(tmp_path):
    a = pattern(np.float32)
    np.save(tmp_path / "v.npy", a)
    with pytest.raises(InputError, match="no voxel size"):
        read_volume(tmp_path / "v.npy")
    assert_volume(read_volume(tmp_path / "v.npy", voxel_size_mm=SPACING), a, SPACING,
                  "npy", "user")


def test_missing_path(tmp_path):
    with pytest.raises(InputError, match="nope.nrrd"):
        read_volume(tmp_path / "nope.nrrd")


def test_unknown_extension(tmp_path):
    p = tmp_path / "v.xyz"
    p.write_bytes(b"123")
    with pytest.raises(InputError, match="unknown file type") as exc:
        read_volume(p)
    assert "NRRD" in exc.value.fix and "SkyScan" in exc.value.fix
    assert ".nii.gz" in SUPPORTED_FORMATS


def test_empty_folder(tmp_path):
    with pytest.raises(InputError, match="no volume"):
        read_volume(tmp_path)


def test_2d_images_refused(tmp_path):
    import tifffile

    img = sitk.GetImageFromArray(pattern()[0])
    img.SetSpacing((0.01, 0.01))
    sitk.WriteImage(img, str(tmp_path / "flat.nrrd"))
    with pytest.raises(InputError, match="2-D"):
        read_volume(tmp_path / "flat.nrrd")
    tifffile.imwrite(tmp_path / "flat.tif", pattern()[0])
    with pytest.raises(InputError, match="2-D"):
        read_volume(tmp_path / "flat.tif", voxel_size_mm=0.01)
    np.save(tmp_path / "flat.npy", pattern()[:1])
    with pytest.raises(InputError, match="2-D"):
        read_volume(tmp_path / "flat.npy", voxel_size_mm=0.01)


@pytest.mark.parametrize("name", ["bad.nrrd", "bad.nii", "bad.mat", "bad.tif", "bad.npy"])
def test_corrupt_files(tmp_path, name):
    p = tmp_path / name
    if name.endswith(".nrrd"):  # header promises more voxels than stored
        raw_nrrd(p, ["spacings: 1 1 1"], pattern())
        p.write_bytes(p.read_bytes()[:-100])
    else:
        p.write_bytes(b"\x00garbage" * 50)
    with pytest.raises(InputError, match="cannot read"):
        read_volume(p, voxel_size_mm=0.01)


# --------------------------------------------------------------------------- write_nrrd


@pytest.mark.parametrize("dtype", [np.float32, np.bool_, np.uint16])
def test_write_nrrd_roundtrip(tmp_path, dtype):
    a = pattern(np.uint16)
    data = (a > 60) if dtype is np.bool_ else a.astype(dtype)
    vol = Volume(data=data, spacing_mm=SPACING, origin_mm=(0.5, 0.25, 0.125))
    out = write_nrrd(tmp_path / "out.nrrd", vol)
    write_nrrd(tmp_path / "out.nrrd", vol)  # replaces an existing file
    assert [f.name for f in tmp_path.iterdir()] == ["out.nrrd"]  # no temporary left
    back = read_volume(out)
    assert_volume(back, data, SPACING, "nrrd", "header")
    assert back.origin_mm == pytest.approx(vol.origin_mm)


def test_write_nrrd_bad_target(tmp_path):
    vol = Volume(data=pattern(), spacing_mm=SPACING)
    with pytest.raises(InputError, match=".nrrd"):
        write_nrrd(tmp_path / "out.nii", vol)
    out = write_nrrd(tmp_path / "new" / "out.nrrd", vol)  # missing folder is created
    np.testing.assert_array_equal(read_volume(out).data, vol.data)


# --------------------------------------------------------------------------- real data


def test_real_shrew_nrrd():
    p = SHARED / "data" / "shrew" / "Shrew.nrrd"
    if not p.exists():
        pytest.skip("shared data folder absent")
    vol = read_volume(p)
    assert vol.shape == (115, 114, 114)
    np.testing.assert_allclose(vol.spacing_mm, (0.0041,) * 3, rtol=1e-6)
    assert vol.metadata["voxel_size_from"] == "header"


def test_real_femur_mat():
    p = SHARED / "data" / "femur_cubes" / "images" / "1098_1.mat"
    if not p.exists():
        pytest.skip("shared data folder absent")
    with pytest.raises(InputError, match="no voxel size"):
        read_volume(p)
    vol = read_volume(p, voxel_size_mm=0.02)
    assert vol.shape == (100, 100, 100)
    assert vol.data.dtype == np.uint8
    assert vol.metadata["variable"] == "f"
    assert read_volume(p, voxel_size_mm=0.02, variable="f").shape == (100, 100, 100)

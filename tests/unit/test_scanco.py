"""Scanco AIM input (bonesph/io/readers/scanco.py) on files aimio-py's own writer makes:
the data, the voxel size, the position and the density calibration come back; a window
in mg HA/cm^3 becomes the file's native window; a missing reader or calibration is named
with the fix."""

from __future__ import annotations

import numpy as np
import pytest

from bonesph.errors import InputError

aimio = pytest.importorskip("py_aimio", reason="the optional Scanco reader: pip install 'bonesph[scanco]'")

#: a Scanco-like calibration: density [mg HA/cm^3] = native x slope / Mu_Scaling + intercept
MU_SCALING, SLOPE, INTERCEPT = 8192, 1603.5, -391.2


def _aim(path, vol, *, spacing=0.0173, calibrated=True, position=(0, 0, 0)):
    log = aimio.dict_to_log({"Mu_Scaling": MU_SCALING, "HU: mu water": 0.24, "Density: slope": SLOPE,
                             "Density: intercept": INTERCEPT, "Density: unit": "mg HA/ccm"}) if calibrated else ""
    aimio.write_aim(str(path), vol, meta={"element_size": (spacing,) * 3, "processing_log": log,
                                         "position": position})
    return path


def test_aim_round_trip_keeps_data_voxel_size_position_and_calibration(tmp_path):
    from bonesph.io.readers import read_volume

    rng = np.random.default_rng(1)
    vol = (rng.random((12, 14, 16)) * 3000).astype(np.int16)
    v = read_volume(_aim(tmp_path / "SCAN.AIM;1", vol, position=(3, 4, 5)))  # an OpenVMS version suffix
    assert np.array_equal(v.data, vol) and v.data.dtype == np.int16
    # the header stores the element size as float32: 0.0173 to 1e-7 relative
    assert v.spacing_mm == pytest.approx((0.0173,) * 3, rel=1e-7)
    assert v.metadata["format"] == "aim" and v.metadata["voxel_size_from"] == "header"
    assert v.origin_mm == pytest.approx((5 * 0.0173, 4 * 0.0173, 3 * 0.0173), rel=1e-6)  # (z, y, x)
    cal = v.metadata["density_calibration"]
    assert cal["slope"] == pytest.approx(SLOPE / MU_SCALING) and cal["intercept"] == pytest.approx(INTERCEPT)


def test_density_window_becomes_the_native_window(tmp_path):
    """A window of 400-2000 mg HA/cm^3 is native (400 - b) / m .. (2000 - b) / m, and the
    specimen built with it equals the one built with that native window."""
    from bonesph.io.readers import read_volume
    from bonesph.specimen.build import PoolingOptions, specimen_from_scan
    from bonesph.specimen.segmentation import native_window

    rng = np.random.default_rng(2)
    vol = (rng.random((24, 24, 24)) * 12000).astype(np.int16)
    p = _aim(tmp_path / "bone.aim", vol, spacing=0.05)
    v = read_volume(p)
    m = SLOPE / MU_SCALING
    lo, hi = native_window(v, 400.0, 2000.0)
    assert (lo, hi) == pytest.approx(((400.0 - INTERCEPT) / m, (2000.0 - INTERCEPT) / m))
    opts = PoolingOptions(group=4, resin_mm=0.0)
    a, _ = specimen_from_scan(p, density_window=(400.0, 2000.0), options=opts, with_morphometry=False)
    b, _ = specimen_from_scan(p, window=(lo, hi), options=opts, with_morphometry=False)
    assert a.positions.shape == b.positions.shape and np.array_equal(a.positions, b.positions)
    plain = read_volume(_aim(tmp_path / "plain.aim", vol, calibrated=False))
    assert plain.metadata["density_calibration"] is None
    with pytest.raises(InputError, match="no density calibration"):
        native_window(plain, 400.0, 2000.0)
    with pytest.raises(InputError, match="give one of them"):
        specimen_from_scan(p, window=(1, 2), density_window=(400.0, 2000.0), options=opts)


def test_missing_reader_is_named_with_the_install_command(tmp_path, monkeypatch):
    import builtins

    from bonesph.io.readers import read_volume

    p = _aim(tmp_path / "x.isq", np.zeros((4, 4, 4), np.int16))
    real = builtins.__import__

    def no_aimio(name, *a, **k):
        if name == "py_aimio":
            raise ImportError("no")
        return real(name, *a, **k)

    monkeypatch.setattr(builtins, "__import__", no_aimio)
    with pytest.raises(InputError, match=r"bonesph\[scanco\]"):
        read_volume(p)

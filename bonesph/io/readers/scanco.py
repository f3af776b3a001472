"""Scanco Medical microCT files: AIM (processed images) and ISQ (reconstructions), through
the optional ``aimio-py`` (MIT; Python bindings of Numerics88's AimIO, the reference C++
reader of the format): ``pip install 'bonesph[scanco]'``.

Chosen over ``itk-ioscanco`` (Apache-2.0) by measurement on this machine (2026-12-17):
both have wheels for CPython 3.11-3.13; aimio-py is a 1.7 MB wheel needing only NumPy,
itk-ioscanco pulls ITK (556 MB installed); aimio-py's AIM round trip (its own writer, read
back) keeps the data, the voxel size, the position and the processing log; it reads the
AIM itk-ioscanco writes, while itk-ioscanco misread the AIM (v3) aimio-py writes; neither
writes ISQ without scanner metadata (itk-ioscanco refused: "invalid date string"), so the
tests use AIM files.

The voxel size is the header's element size; the density calibration (native value ->
mg HA/cm^3, density = native x slope / Mu_Scaling + intercept) is read from the AIM's
processing log (``Mu_Scaling``, ``Density: slope``, ``Density: intercept``) or the ISQ
header, and kept in ``Volume.metadata["density_calibration"]`` so that a window may be
given in mg HA/cm^3 (:func:`bonesph.specimen.segmentation.native_window`).

Internal to :mod:`bonesph.io.readers`: import the public API from there.
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np

from bonesph.errors import InputError
from bonesph.io.readers.common import Spacing, _finish, _reading
from bonesph.io.volume import Volume

__all__: list[str] = []

#: Scanco files often carry an OpenVMS version suffix: SCAN.AIM;1
SCANCO_NAME = re.compile(r"\.(aim|isq)(;\d+)?$", re.IGNORECASE)
_INSTALL = "install the Scanco reader: pip install 'bonesph[scanco]' (aimio-py, MIT)"


def scanco_kind(path: Path) -> str | None:
    """'aim' or 'isq' for a Scanco file name (version suffix allowed), else None."""
    m = SCANCO_NAME.search(path.name)
    return m.group(1).lower() if m else None


def _aimio():
    try:
        import py_aimio
    except ImportError:
        raise InputError("reading Scanco AIM/ISQ files needs the optional reader aimio-py", _INSTALL) from None
    return py_aimio


def _read_scanco(path: Path, user: Spacing | None) -> Volume:
    """An AIM or ISQ file as a Volume in native values, its voxel size and density
    calibration from the header."""
    a = _aimio()
    kind = scanco_kind(path)
    with _reading(path, f"a Scanco {kind.upper()} file"):
        arr, meta = (a.read_aim if kind == "aim" else a.read_isq)(str(path))
    size = meta.get("element_size") or meta.get("spacing")
    header = None
    if size is not None and all(float(s) > 0 for s in size):
        header = (float(size[2]), float(size[1]), float(size[0]))  # the header's (x, y, z) -> (z, y, x)
    pos = meta.get("position") or (0, 0, 0)
    sp = header or user or (1.0, 1.0, 1.0)
    origin = (float(pos[2]) * sp[0], float(pos[1]) * sp[1], float(pos[0]) * sp[2])
    md = {"scanco_kind": kind, "dimensions_xyz": list(meta.get("dimensions", ())),
          "density_calibration": _calibration(a, kind, meta)}
    return _finish(np.asarray(arr), path, kind, header, user, origin=origin, meta=md)


def _calibration(a, kind: str, meta: dict) -> dict | None:
    """{"slope": mg HA/cm^3 per native unit, "intercept": mg HA/cm^3, "unit"} or None."""
    try:
        if kind == "aim":
            log = meta.get("processing_log_raw") or meta.get("processing_log") or ""
            if isinstance(log, dict):
                log = a.dict_to_log(log)
            m, b = a.get_aim_density_equation(log)
        else:
            m, b = a.get_isq_density_equation(meta)
    except (ValueError, KeyError, TypeError, ZeroDivisionError):
        return None
    if not (np.isfinite(m) and np.isfinite(b) and m != 0):
        return None
    return {"slope": float(m), "intercept": float(b), "unit": "mg HA/cm^3"}

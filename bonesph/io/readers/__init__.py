"""Read 3-D greyscale or binary volumes from the file formats microCT users meet.

One entry point, :func:`read_volume`, turns a file or a folder into a
:class:`~bonesph.io.volume.Volume` (data indexed ``[z, y, x]``, voxel size in mm along
the same axes). Supported inputs are listed in :data:`SUPPORTED_FORMATS`.

Voxel size policy: the voxel size is taken from the file's header (or, for SkyScan, the
reconstruction log) only when the header really carries it. Several libraries report a
spacing of 1.0 when a header has none; this module never accepts such a default. When
neither the file nor the caller gives a voxel size, :class:`~bonesph.errors.InputError`
asks for ``--voxel-size MM``. A voxel size given by the caller always wins over the
header. ``Volume.metadata['voxel_size_from']`` records where it came from:
``'header'``, ``'log'`` (SkyScan) or ``'user'``; when the caller overrides a header
value, the header's value is kept in ``metadata['header_voxel_size_mm']``.

:func:`write_nrrd` saves a volume (atomically) so that :func:`read_volume` reads it back
with the same data, voxel size and origin.

This module picks the reader; each format family has its own module:
``nrrd_nifti_metaimage`` (NRRD, NIfTI, MetaImage, and :func:`write_nrrd`), ``dicom``,
``tiff_stack`` (multipage TIFF and TIFF slice folders), ``skyscan``, ``matlab``
(``.mat``), ``numpy_file`` (``.npy``) and ``scanco`` (AIM, ISQ; optional aimio-py);
``common`` holds what they share.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path

from bonesph.errors import InputError
from bonesph.io.readers.common import Spacing, _reading, _user_spacing, _visible_files
from bonesph.io.readers.dicom import _read_dicom
from bonesph.io.readers.matlab import _read_mat
from bonesph.io.readers.nrrd_nifti_metaimage import _read_sitk_file, write_nrrd
from bonesph.io.readers.numpy_file import _read_npy
from bonesph.io.readers.scanco import _read_scanco, scanco_kind
from bonesph.io.readers.skyscan import _SKYSCAN_SLICE, _read_skyscan
from bonesph.io.readers.tiff_stack import _TIFF_EXT, _read_tiff_file, _read_tiff_folder
from bonesph.io.volume import Volume

__all__ = ["SUPPORTED_FORMATS", "read_volume", "write_nrrd"]

SUPPORTED_FORMATS = """\
  NRRD       .nrrd, .nhdr
  NIfTI      .nii, .nii.gz
  MetaImage  .mhd (with its .raw), .mha
  DICOM      a folder holding one series of .dcm slices (or one .dcm file in it)
  TIFF       a multipage .tif/.tiff file, or a folder of single-page .tif slices
  SkyScan    a Bruker SkyScan reconstruction folder (*_rec.log and *_recNNNN.bmp/png/jpg/tif)
  MATLAB     .mat (v5 or v7.3) holding a 3-D array; pick it with --variable NAME
  NumPy      .npy holding a 3-D array (needs --voxel-size)
  Scanco     .aim, .isq (also with a ;N version suffix); needs pip install 'bonesph[scanco]'"""

_SITK_EXT = {".nrrd": "nrrd", ".nhdr": "nrrd", ".nii": "nifti", ".nii.gz": "nifti",
             ".mhd": "metaimage", ".mha": "metaimage"}
_SLICE_IMAGE_EXT = (".bmp", ".png", ".jpg", ".jpeg")


def read_volume(
    path: str | os.PathLike,
    *,
    voxel_size_mm: float | Sequence[float] | None = None,
    variable: str | None = None,
    series_id: str | None = None,
) -> Volume:
    """Read a 3-D greyscale or binary volume from a file or a folder of slices.

    The format is chosen from the extension (files) or the folder's content (DICOM
    series, TIFF slices, SkyScan reconstruction); see :data:`SUPPORTED_FORMATS`. The
    returned data keep the file's pixel type (no rescaling other than the DICOM
    rescale slope/intercept that the DICOM reader applies) and are indexed
    ``[z, y, x]``: for NRRD, NIfTI, MetaImage, DICOM and TIFF, x is the fastest-varying
    (column) axis of the file and z the slice axis. MATLAB ``.mat`` and ``.npy`` arrays
    are taken as stored: their axes, in MATLAB's ``size()`` order or NumPy's shape
    order, are taken as ``[z, y, x]``.

    Colour slices whose red, green and blue channels are equal (grey images saved as
    RGB, e.g. SkyScan BMPs) are reduced to one channel; true colour images are refused.

    Args:
        path: the file, or the folder holding a DICOM series, TIFF slices or a SkyScan
            reconstruction. A ``.dcm`` file stands for the series it belongs to.
        voxel_size_mm: voxel edge length [mm]; a number for isotropic voxels or three
            numbers ``(dz, dy, dx)``. Overrides whatever the file says. Required when
            the file carries no voxel size (MATLAB, NumPy, plain TIFF, NRRD without
            spacing, NIfTI with unknown units, ...).
        variable: name of the array to read from a ``.mat`` file; optional when the
            file holds exactly one 3-D numeric array.
        series_id: DICOM SeriesInstanceUID to read when the folder holds several series.

    Returns:
        The volume, with ``spacing_mm`` = (dz, dy, dx) [mm], ``origin_mm`` from the
        header when it has one [mm], ``source`` = the path, and ``metadata`` holding at
        least ``format`` (``'nrrd'``, ``'nifti'``, ``'metaimage'``, ``'dicom'``,
        ``'tiff'``, ``'skyscan'``, ``'mat'`` or ``'npy'``) and ``voxel_size_from``
        (``'header'``, ``'log'`` or ``'user'``).

    Raises:
        InputError: the path does not exist, the format is unknown, the file is
            unreadable or corrupt, the image is not 3-D (a single slice, several
            channels or time points), the voxel size is missing, or the choice of
            variable/series is ambiguous.
    """
    user = _user_spacing(voxel_size_mm)
    p = Path(path).expanduser()
    if not p.exists():
        raise InputError(f"{p}: no such file or folder",
                         "check the path (relative paths start from the current folder)")
    if p.is_dir():
        return _read_folder(p, user, series_id)

    name = p.name.lower()
    if scanco_kind(p):
        return _read_scanco(p, user)
    ext = ".nii.gz" if name.endswith(".nii.gz") else p.suffix.lower()
    if ext in _SITK_EXT:
        return _read_sitk_file(p, _SITK_EXT[ext], user)
    if ext == ".dcm":
        return _read_dicom(p.parent, user, series_id, one_file=p)
    if ext in _TIFF_EXT:
        return _read_tiff_file(p, user)
    if ext == ".log":
        return _read_skyscan(p.parent, user, log=p)
    if ext in _SLICE_IMAGE_EXT:
        raise InputError(
            f"{p}: a single {ext[1:].upper()} image is one 2-D slice, not a volume",
            f"pass the folder holding all the slices ({p.parent}); supported inputs:\n"
            + SUPPORTED_FORMATS)
    if ext == ".mat":
        return _read_mat(p, user, variable)
    if ext == ".npy":
        return _read_npy(p, user)
    raise InputError(f"{p}: unknown file type {ext or '(no extension)'!r}",
                     "give one of the supported inputs:\n" + SUPPORTED_FORMATS)


def _read_folder(folder: Path, user: Spacing | None, series_id: str | None) -> Volume:
    """Pick the reader from what the folder holds."""
    files = _visible_files(folder)
    if any(_SKYSCAN_SLICE.match(f.name) for f in files):
        return _read_skyscan(folder, user)
    if any(f.suffix.lower() == ".dcm" for f in files):
        return _read_dicom(folder, user, series_id)
    tiffs = [f for f in files if f.suffix.lower() in _TIFF_EXT]
    if len(tiffs) == 1:
        return _read_tiff_file(tiffs[0], user)
    if tiffs:
        return _read_tiff_folder(folder, tiffs, user)
    import SimpleITK as sitk

    with _reading(folder, "a DICOM folder"):
        ids = sitk.ImageSeriesReader.GetGDCMSeriesIDs(str(folder))
    if ids:  # DICOM files without the .dcm extension
        return _read_dicom(folder, user, series_id)
    raise InputError(f"{folder}: the folder holds no volume this program can read",
                     "give a file or a folder of one of these kinds:\n" + SUPPORTED_FORMATS)

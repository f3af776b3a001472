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
"""

from __future__ import annotations

import math
import os
import re
import uuid
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from pathlib import Path

import numpy as np

from bonesph.errors import InputError
from bonesph.io.volume import Volume

__all__ = ["read_volume", "write_nrrd", "SUPPORTED_FORMATS"]

SUPPORTED_FORMATS = """\
  NRRD       .nrrd, .nhdr
  NIfTI      .nii, .nii.gz
  MetaImage  .mhd (with its .raw), .mha
  DICOM      a folder holding one series of .dcm slices (or one .dcm file in it)
  TIFF       a multipage .tif/.tiff file, or a folder of single-page .tif slices
  SkyScan    a Bruker SkyScan reconstruction folder (*_rec.log and *_recNNNN.bmp/png/jpg/tif)
  MATLAB     .mat (v5 or v7.3) holding a 3-D array; pick it with --variable NAME
  NumPy      .npy holding a 3-D array (needs --voxel-size)"""

_VOXEL_FIX = (
    "pass the voxel edge length in millimetres with --voxel-size MM "
    "(e.g. --voxel-size 0.01733 for 17.33 um voxels; from Python, "
    "read_volume(..., voxel_size_mm=0.01733)); three values are taken as (dz, dy, dx)"
)

# Length units -> millimetres. Keys are normalised by _unit_to_mm.
_UNITS_MM = {
    "mm": 1.0, "millimeter": 1.0, "millimeters": 1.0, "millimetre": 1.0, "millimetres": 1.0,
    "um": 1e-3, "micron": 1e-3, "microns": 1e-3, "micrometer": 1e-3, "micrometers": 1e-3,
    "micrometre": 1e-3, "micrometres": 1e-3,
    "nm": 1e-6, "nanometer": 1e-6, "nanometers": 1e-6, "nanometre": 1e-6, "nanometres": 1e-6,
    "cm": 10.0, "centimeter": 10.0, "centimeters": 10.0, "centimetre": 10.0, "centimetres": 10.0,
    "m": 1e3, "meter": 1e3, "meters": 1e3, "metre": 1e3, "metres": 1e3,
}

_SITK_EXT = {".nrrd": "nrrd", ".nhdr": "nrrd", ".nii": "nifti", ".nii.gz": "nifti",
             ".mhd": "metaimage", ".mha": "metaimage"}
_TIFF_EXT = (".tif", ".tiff")
_SLICE_IMAGE_EXT = (".bmp", ".png", ".jpg", ".jpeg")
_SKYSCAN_SLICE = re.compile(r"^(?P<prefix>.*)_rec(?P<num>\d+)\.(?:bmp|png|jpe?g|tiff?)$",
                            re.IGNORECASE)
_MAT_NUMERIC = {"double", "single", "logical", "int8", "uint8", "int16", "uint16",
                "int32", "uint32", "int64", "uint64"}
# Optional voxel-size variables in a .mat file (name -> factor to mm). Only names that
# state their unit are accepted, so that no unit is ever guessed.
_MAT_SPACING_VARS = {"voxel_size_mm": 1.0, "voxelsize_mm": 1.0, "spacing_mm": 1.0,
                     "voxel_size_um": 1e-3, "voxelsize_um": 1e-3, "spacing_um": 1e-3}
_NUMBER = re.compile(r"[-+]?(?:\d+(?:[.,]\d*)?|[.,]\d+)(?:[eE][-+]?\d+)?")

Spacing = tuple[float, float, float]


# --------------------------------------------------------------------------- public API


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


def write_nrrd(path: str | os.PathLike, volume: Volume, *, compress: bool = True) -> Path:
    """Save a volume as an NRRD file, atomically, with its voxel size and origin in mm.

    The file is written to a temporary name in the target folder and then moved over
    ``path`` with :func:`os.replace`, so a reader never sees a half-written file and an
    existing file is replaced only once the new one is complete. Boolean data are
    stored as 0/1 ``uint8`` with the header field ``bonesph_dtype:=bool``;
    :func:`read_volume` turns them back into booleans. ``float16`` is stored as
    ``float32``.

    Args:
        path: target file; must end in ``.nrrd``.
        volume: the volume to save; its ``spacing_mm`` (dz, dy, dx) [mm] and
            ``origin_mm`` [mm] go into the header's ``space directions`` and
            ``space origin`` (x, y, z order, as NRRD wants).
        compress: gzip the voxel data.

    Returns:
        The path written.

    Raises:
        InputError: the extension is not ``.nrrd``, or the folder (created when
            missing) or the file cannot be written.
    """
    import SimpleITK as sitk

    p = Path(path).expanduser()
    if p.suffix.lower() != ".nrrd":
        raise InputError(f"{p}: write_nrrd writes .nrrd files only",
                         "give an output name ending in .nrrd")
    folder = p.parent
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise InputError(f"{p}: cannot create the folder {folder}: {_short(exc)}",
                         "choose an output path in a writable folder") from exc
    data = volume.data
    is_bool = data.dtype == np.bool_
    if is_bool:
        data = data.view(np.uint8)
    elif data.dtype == np.float16:
        data = data.astype(np.float32)
    img = sitk.GetImageFromArray(data)
    img.SetSpacing(tuple(float(s) for s in reversed(volume.spacing_mm)))
    img.SetOrigin(tuple(float(o) for o in reversed(volume.origin_mm)))
    if is_bool:
        img.SetMetaData("bonesph_dtype", "bool")
    tmp = folder / f".{p.name}.{uuid.uuid4().hex[:12]}.tmp.nrrd"
    try:
        sitk.WriteImage(img, str(tmp), compress)
        os.replace(tmp, p)
    except (RuntimeError, OSError) as exc:
        raise InputError(f"{p}: cannot write the NRRD file: {_short(exc)}",
                         "check the folder is writable and the disk is not full") from exc
    finally:
        if tmp.exists():
            tmp.unlink()
    return p


# --------------------------------------------------------------------------- helpers


def _short(exc: BaseException, limit: int = 400) -> str:
    """A one-line, length-limited version of an exception's message."""
    text = " ".join(str(exc).split()) or type(exc).__name__
    return text if len(text) <= limit else text[: limit - 3] + "..."


@contextmanager
def _reading(path: Path, what: str) -> Iterator[None]:
    """Turn a reader library's failure into an InputError naming the file."""
    try:
        yield
    except (InputError, MemoryError):
        raise
    except Exception as exc:  # the libraries raise many types for corrupt files
        raise InputError(
            f"{path}: cannot read it as {what}: {_short(exc)}",
            "check that the file is complete (not truncated) and really is " + what,
        ) from exc


def _user_spacing(value: float | Sequence[float] | None) -> Spacing | None:
    """Validate the caller's voxel size; a number means isotropic voxels."""
    if value is None:
        return None
    if isinstance(value, (bool, np.bool_)):
        raise InputError(f"voxel size {value!r} is not a number", _VOXEL_FIX)
    if isinstance(value, (int, float, np.integer, np.floating)) or (
            isinstance(value, np.ndarray) and value.ndim == 0):
        vals = (float(value),) * 3
    else:
        try:
            vals = tuple(float(v) for v in value)  # type: ignore[union-attr]
        except (TypeError, ValueError):
            raise InputError(f"voxel size {value!r} is not a number or 3 numbers",
                             _VOXEL_FIX) from None
        if len(vals) == 1:
            vals = vals * 3
    if len(vals) != 3:
        raise InputError(f"voxel size {value!r} must be one number or three (dz, dy, dx)",
                         _VOXEL_FIX)
    if not all(math.isfinite(v) and v > 0 for v in vals):
        raise InputError(f"voxel size {value!r} mm must be positive", _VOXEL_FIX)
    return vals  # type: ignore[return-value]


def _unit_to_mm(unit: str | None) -> float | None:
    """Millimetres per ``unit`` (a length unit name), or None when unknown."""
    if unit is None:
        return None
    u = unit.strip().strip('"').strip().lower()
    u = u.replace("\\u00b5", "u").replace("\u00b5", "u").replace("\u03bc", "u")
    return _UNITS_MM.get(u)


def _finish(data: np.ndarray, path: Path, fmt: str, header: Spacing | None,
            user: Spacing | None, *, origin: Sequence[float] = (0.0, 0.0, 0.0),
            found_in: str = "header", meta: dict | None = None) -> Volume:
    """Check the array is a volume, choose the voxel size and build the Volume."""
    data = _check_3d(data, path)
    spacing = _choose_spacing(path, header, user, fmt)
    md = {"format": fmt, "voxel_size_from": "user" if user else found_in}
    if user and header:
        md["header_voxel_size_mm"] = tuple(header)
    md.update(meta or {})
    return Volume(data=data, spacing_mm=spacing, source=str(path),
                  origin_mm=tuple(origin), metadata=md)  # type: ignore[arg-type]


def _choose_spacing(path: Path, header: Spacing | None, user: Spacing | None,
                    fmt: str, hint: str = "") -> Spacing:
    """The caller's voxel size, else the header's, else an InputError."""
    if user is not None:
        return user
    if header is not None:
        return header
    raise InputError(f"{path}: the {fmt} data carry no voxel size{hint}", _VOXEL_FIX)


def _check_3d(data: np.ndarray, path: Path) -> np.ndarray:
    """Drop singleton extra axes and refuse anything that is not a 3-D stack."""
    while data.ndim > 3 and 1 in data.shape:
        data = data.squeeze(axis=data.shape.index(1))
    if data.ndim == 2 or (data.ndim == 3 and min(data.shape) == 1):
        raise InputError(
            f"{path}: this is a single 2-D image (shape {data.shape}), not a 3-D volume",
            "give a stack of slices: a 3-D file, a folder of slices or a multipage TIFF")
    if data.ndim != 3:
        raise InputError(
            f"{path}: expected a 3-D volume, got {data.ndim}-D data of shape {data.shape}",
            "save a single 3-D greyscale stack (one channel, one time point)")
    return data


def _grey(arr: np.ndarray, path: Path | str) -> np.ndarray:
    """Reduce a colour array (channels last) to one channel when it is really grey.

    Grey images saved as RGB(A) or grey+alpha have equal colour channels (and a
    constant alpha); those give channel 0 without any conversion. True colour images
    are refused rather than converted with some arbitrary weighting.
    """
    nc = arr.shape[-1]
    if nc == 1:
        return arr[..., 0]
    if nc not in (2, 3, 4):
        raise InputError(f"{path}: {nc}-channel image, expected greyscale",
                         "save a single-channel greyscale image")
    colour = 1 if nc == 2 else 3
    first = arr[..., 0]
    same = all(np.array_equal(first, arr[..., c]) for c in range(1, colour))
    if nc in (2, 4):
        alpha = arr[..., nc - 1]
        same = same and bool(np.all(alpha == alpha.flat[0]))
    if not same:
        raise InputError(
            f"{path}: colour image (channels differ), expected greyscale",
            "convert the slices to 8- or 16-bit greyscale first "
            "(e.g. Fiji: Image > Type > 8-bit) and read them again")
    return np.ascontiguousarray(first)


# --------------------------------------------------------------------------- folders


def _natural_key(name: str) -> list:
    """Sort key that orders 'slice2' before 'slice10'."""
    return [int(t) if t.isdigit() else t.lower() for t in re.split(r"(\d+)", name)]


def _visible_files(folder: Path) -> list[Path]:
    return [f for f in folder.iterdir() if f.is_file() and not f.name.startswith(".")]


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


# --------------------------------------------------------------------------- SimpleITK


def _read_sitk_file(path: Path, fmt: str, user: Spacing | None) -> Volume:
    """NRRD, NIfTI and MetaImage through SimpleITK, voxel size checked in the header."""
    import SimpleITK as sitk

    what = {"nrrd": "an NRRD file", "nifti": "a NIfTI file",
            "metaimage": "a MetaImage file"}[fmt]
    reader = sitk.ImageFileReader()
    reader.SetFileName(str(path))
    with _reading(path, what):
        reader.ReadImageInformation()
    size = reader.GetSize()
    if len(size) < 3 or sum(s > 1 for s in size) < 3:
        raise InputError(
            f"{path}: this is a single 2-D image (size {size}), not a 3-D volume",
            "give a stack of slices: a 3-D file, a folder of slices or a multipage TIFF")

    origin = tuple(reversed(reader.GetOrigin()[:3]))
    if fmt == "nrrd":
        header, nrrd_origin = _nrrd_spacing(path)
        origin = nrrd_origin if nrrd_origin is not None else (0.0, 0.0, 0.0)
    elif fmt == "metaimage":
        header = _metaimage_spacing(path)
    else:
        header = _nifti_spacing(path, reader)  # ITK already gives the origin in mm
    _choose_spacing(path, header, user, fmt)  # fail before reading the voxels

    with _reading(path, what):
        img = reader.Execute()
        arr = sitk.GetArrayFromImage(img)
        ncomp = img.GetNumberOfComponentsPerPixel()
        as_bool = (reader.HasMetaDataKey("bonesph_dtype")
                   and reader.GetMetaData("bonesph_dtype").strip() == "bool")
    del img
    if ncomp > 1:
        arr = _grey(arr, path)
    if as_bool:
        arr = arr.astype(bool)
    return _finish(arr, path, fmt, header, user, origin=origin)


def _header_text(path: Path, limit: int = 1 << 20) -> str:
    """The ASCII header of an attached-header file: bytes up to the first blank line."""
    buf = b""
    with open(path, "rb") as fh:
        while len(buf) < limit:
            chunk = fh.read(65536)
            if not chunk:
                break
            buf += chunk
            m = re.search(rb"\r?\n\r?\n", buf)
            if m:
                buf = buf[: m.start()]
                break
    return buf.decode("latin-1")


def _nrrd_fields(path: Path) -> dict[str, str]:
    """NRRD header fields (lower-case names; key:=value pairs and comments skipped)."""
    with _reading(path, "an NRRD file"):
        text = _header_text(path)
    lines = text.splitlines()
    if not lines or not lines[0].startswith("NRRD"):
        raise InputError(f"{path}: not an NRRD file (no NRRD magic line)",
                         "check the file, or give it the extension of its real format")
    fields: dict[str, str] = {}
    for line in lines[1:]:
        if line.startswith("#") or ":" not in line:
            continue
        kv, sep = line.find(":="), line.find(": ")
        if kv >= 0 and (sep < 0 or kv < sep):  # a key:=value pair, not a field
            continue
        key, val = line.split(":", 1)
        fields[key.strip().lower()] = val.strip()
    return fields


def _quoted(text: str) -> list[str]:
    """The quoted strings of an NRRD per-axis field such as ``space units``."""
    return re.findall(r'"([^"]*)"', text)


def _unit_factors(path: Path, units: list[str], n: int, field: str) -> list[float]:
    """Millimetres per unit for each of ``n`` entries (empty or missing = mm)."""
    if not units:
        return [1.0] * n
    out = []
    for u in (units + [""] * n)[:n]:
        if not u.strip():
            out.append(1.0)
            continue
        f = _unit_to_mm(u)
        if f is None:
            raise InputError(f"{path}: unknown length unit {u!r} in the '{field}' field",
                             _VOXEL_FIX)
        out.append(f)
    return out


def _nrrd_spacing(path: Path) -> tuple[Spacing | None, Spacing | None]:
    """Voxel size (dz, dy, dx) [mm] and origin (z, y, x) [mm] from an NRRD header.

    The spacing is taken from ``space directions`` (length of each axis vector, each
    world component scaled by its ``space units``) or else from ``spacings`` (scaled by
    the per-axis ``units``). Missing units mean mm. Without either field, None.
    """
    fields = _nrrd_fields(path)
    spacing: list[float] | None = None
    world_f: list[float] | None = None
    if "space units" in fields:
        units = _quoted(fields["space units"])
        world_f = _unit_factors(path, units, len(units), "space units")
    if "space directions" in fields:
        vecs = re.findall(r"\(([^)]*)\)|none", fields["space directions"])
        spacing = []
        for v in vecs:
            if not v:  # 'none': a non-spatial axis (e.g. colour)
                continue
            comps = [float(c) for c in v.split(",")]
            fac = world_f if world_f and len(world_f) == len(comps) else [1.0] * len(comps)
            spacing.append(math.sqrt(sum((c * f) ** 2 for c, f in zip(comps, fac))))
    elif "spacings" in fields:
        vals = [float(t) for t in fields["spacings"].split()]
        fac = _unit_factors(path, _quoted(fields.get("units", "")), len(vals), "units")
        spacing = [v * f for v, f in zip(vals, fac) if math.isfinite(v)]
    header = tuple(reversed(spacing)) if spacing and len(spacing) == 3 else None

    origin = None
    if "space origin" in fields:
        m = re.search(r"\(([^)]*)\)", fields["space origin"])
        if m:
            comps = [float(c) for c in m.group(1).split(",")]
            fac = world_f if world_f and len(world_f) == len(comps) else [1.0] * len(comps)
            if len(comps) == 3:
                origin = tuple(reversed([c * f for c, f in zip(comps, fac)]))
    return header, origin  # type: ignore[return-value]


def _metaimage_spacing(path: Path) -> Spacing | None:
    """Voxel size (dz, dy, dx) from a MetaImage ``ElementSpacing``/``ElementSize`` line.

    MetaImage has no unit field; its values are taken as mm (the ITK convention).
    """
    with _reading(path, "a MetaImage file"):
        with open(path, "rb") as fh:
            head = fh.read(1 << 16).decode("latin-1")
    found: dict[str, list[float]] = {}
    for line in head.splitlines():
        if "=" not in line:
            continue
        key, val = (s.strip() for s in line.split("=", 1))
        k = key.lower()
        if k in ("elementspacing", "elementsize"):
            try:
                found[k] = [float(t) for t in val.split()]
            except ValueError:
                raise InputError(f"{path}: cannot read the {key} line {val!r}",
                                 _VOXEL_FIX) from None
        if k == "elementdatafile":  # binary data follow in a .mha
            break
    vals = found.get("elementspacing") or found.get("elementsize")
    if not vals or len(vals) < 3:
        return None
    return tuple(reversed(vals[:3]))  # type: ignore[return-value]


def _nifti_spacing(path: Path, reader) -> Spacing | None:
    """Voxel size (dz, dy, dx) [mm] from NIfTI pixdim and xyzt_units.

    Spatial unit code 0 (unknown) means no voxel size; 1 = m, 2 = mm, 3 = um.
    """
    try:
        code = int(reader.GetMetaData("xyzt_units")) & 0x07
        pix = [float(reader.GetMetaData(f"pixdim[{i}]")) for i in (1, 2, 3)]
    except (RuntimeError, ValueError):
        return None
    factor = {1: 1e3, 2: 1.0, 3: 1e-3}.get(code)
    if factor is None:
        return None
    return tuple(abs(p) * factor for p in reversed(pix))  # type: ignore[return-value]


# --------------------------------------------------------------------------- DICOM


def _read_dicom(folder: Path, user: Spacing | None, series_id: str | None,
                one_file: Path | None = None) -> Volume:
    """A DICOM series via SimpleITK's ImageSeriesReader (files sorted by position)."""
    import SimpleITK as sitk

    with _reading(folder, "a DICOM series"):
        ids = list(sitk.ImageSeriesReader.GetGDCMSeriesIDs(str(folder)))
    if not ids:
        raise InputError(f"{folder}: no readable DICOM series found",
                         "check the folder holds the .dcm slices of one scan")
    files_of = {}
    with _reading(folder, "a DICOM series"):
        for sid in ids:
            files_of[sid] = list(
                sitk.ImageSeriesReader.GetGDCMSeriesFileNames(str(folder), sid))
    if series_id is not None:
        if series_id not in files_of:
            raise InputError(f"{folder}: no DICOM series {series_id!r}; the folder holds "
                             + ", ".join(ids), "pass one of these series ids")
        sid = series_id
    elif len(ids) == 1:
        sid = ids[0]
    else:
        owner = None
        if one_file is not None:
            target = one_file.resolve()
            owner = [s for s, fs in files_of.items()
                     if any(Path(f).resolve() == target for f in fs)]
        if owner and len(owner) == 1:
            sid = owner[0]
        else:
            listing = "\n".join(f"    {s} ({len(files_of[s])} files)" for s in ids)
            raise InputError(
                f"{folder}: the folder holds {len(ids)} DICOM series:\n{listing}",
                "give the path of one .dcm file of the series you want, move each "
                "series into its own folder, or (from Python) pass series_id=...")
    files = files_of[sid]

    first = sitk.ImageFileReader()
    first.SetFileName(files[0])
    with _reading(Path(files[0]), "a DICOM file"):
        first.ReadImageInformation()
    has = first.HasMetaDataKey
    in_plane = has("0028|0030") or has("0018|1164")
    if len(files) > 1:
        along_z = has("0020|0032")
    else:
        along_z = has("0018|0088") or has("0018|0050")

    reader = sitk.ImageSeriesReader()
    reader.SetFileNames(files)
    with _reading(folder, "a DICOM series"):
        img = reader.Execute()
        arr = sitk.GetArrayFromImage(img)
        ncomp = img.GetNumberOfComponentsPerPixel()
        sp = img.GetSpacing()
        origin = tuple(reversed(img.GetOrigin()))
    del img
    if ncomp > 1:
        arr = _grey(arr, folder)
    header = tuple(float(s) for s in reversed(sp)) if in_plane and along_z else None
    meta = {"series_id": sid, "files": len(files)}
    return _finish(arr, folder, "dicom", header, user,  # type: ignore[arg-type]
                   origin=origin, meta=meta)


# --------------------------------------------------------------------------- TIFF


def _tiff_spacing(tif) -> tuple[Spacing | None, str]:
    """Voxel size (dz, dy, dx) [mm] from ImageJ metadata, and a note when partial.

    ImageJ writes the unit and the slice spacing in its image description and the
    pixel size as XResolution/YResolution (pixels per unit). Without ImageJ metadata
    (a plain TIFF) the voxel size is missing: a TIFF's own resolution is usually a
    meaningless print default, and it has no slice spacing.
    """
    ij = tif.imagej_metadata or {}
    factor = _unit_to_mm(str(ij["unit"])) if "unit" in ij else None
    if factor is None:
        return None, ""
    tags = tif.pages[0].tags

    def pixel(tag: str) -> float | None:
        t = tags.get(tag)
        if t is None:
            return None
        num, den = t.value
        return den / num * factor if num and den else None

    dx, dy = pixel("XResolution"), pixel("YResolution")
    dz = float(ij["spacing"]) * factor if "spacing" in ij else None
    if dx and dy and dz and dz > 0:
        return (dz, dy, dx), ""
    if dx and dy:
        return None, f" (in-plane pixel size {dy:g} x {dx:g} mm found, slice spacing missing)"
    return None, ""


def _tiff_axes(shape: tuple[int, ...], axes: str, path: Path) -> tuple[int | None, bool]:
    """Index of the slice axis in a tifffile series (or None) and whether it has samples."""
    extra = [i for i, a in enumerate(axes) if a not in "YXS" and shape[i] > 1]
    if len(extra) > 1 or (extra and axes[extra[0]] in "CT"):
        desc = ", ".join(f"{a}={n}" for a, n in zip(axes, shape))
        raise InputError(
            f"{path}: the TIFF holds a hyperstack ({desc}); expected one 3-D stack "
            "(Z slices only, one channel C, one time point T)",
            "save a single-channel, single-time-point z-stack (in Fiji: "
            "Image > Hyperstacks > Reduce Dimensionality, or Image > Properties to "
            "declare channels as slices)")
    return (extra[0] if extra else None), "S" in axes


def _read_tiff_file(path: Path, user: Spacing | None) -> Volume:
    """A multipage TIFF (ImageJ stack or plain) via tifffile."""
    import tifffile

    with _reading(path, "a TIFF file"), tifffile.TiffFile(path) as tif:
        series = tif.series[0]
        shape, axes = tuple(series.shape), series.axes
        zaxis, samples = _tiff_axes(shape, axes, path)
        header, note = _tiff_spacing(tif)
        npages = len(tif.pages)
        stack_pages = zaxis is None and npages > 1 and len(tif.series) > 1
        if zaxis is None and not stack_pages:
            raise InputError(
                f"{path}: this is a single 2-D image (shape {shape}), not a 3-D volume",
                f"give a multipage TIFF, or the folder of slices ({path.parent})")
        _choose_spacing(path, header, user, "tiff", note)  # fail before reading
        if stack_pages:  # pages stored as separate series (e.g. differing tags)
            arr = tif.asarray(key=range(npages))
        else:
            arr = series.asarray()
            keep = [i for i, a in enumerate(axes) if i == zaxis or a in "YXS"]
            arr = arr.reshape([shape[i] for i in keep])
    if samples:
        arr = _grey(arr, path)
    return _finish(arr, path, "tiff", header, user, meta={"pages": npages})


def _read_tiff_folder(folder: Path, files: list[Path], user: Spacing | None) -> Volume:
    """A folder of single-page TIFF slices in natural order, stacked without copies."""
    import tifffile

    files = sorted(files, key=lambda f: _natural_key(f.name))
    with _reading(files[0], "a TIFF file"):
        with tifffile.TiffFile(files[0]) as tif:
            header, note = _tiff_spacing(tif)
    _choose_spacing(folder, header, user, "tiff", note)
    arr = _stack_slices(files, lambda f: tifffile.imread(f), "a TIFF file")
    meta = {"files": len(files), "first_file": files[0].name}
    return _finish(arr, folder, "tiff", header, user, meta=meta)


def _stack_slices(files: list[Path], read, what: str) -> np.ndarray:
    """Read 2-D slices into one preallocated [z, y, x] array of the first slice's type."""
    out: np.ndarray | None = None
    for i, f in enumerate(files):
        with _reading(f, what):
            sl = np.asarray(read(f))
        if sl.ndim == 3 and sl.shape[-1] <= 4:  # channels last (RGB, grey+alpha)
            sl = _grey(sl, f)
        if sl.ndim != 2:
            raise InputError(f"{f}: expected a 2-D slice, got shape {sl.shape}",
                             "each file in a slice folder must hold one greyscale slice")
        if out is None:
            out = np.empty((len(files),) + sl.shape, dtype=sl.dtype)
        elif sl.shape != out.shape[1:] or sl.dtype != out.dtype:
            raise InputError(
                f"{f}: slice of shape {sl.shape} and type {sl.dtype} differs from the "
                f"first slice {files[0].name} ({out.shape[1:]}, {out.dtype})",
                "keep only the slices of one scan in the folder")
        out[i] = sl
    assert out is not None
    return out


# --------------------------------------------------------------------------- SkyScan


def _skyscan_pixel_size_mm(log: Path) -> tuple[float | None, str]:
    """Pixel size [mm] from a SkyScan log, and the line it came from.

    Prefers ``Pixel Size (um)`` in the ``[Reconstruction]`` section, then the same key
    in any section, then ``Image Pixel Size (um)``. Key spacing and case are ignored.
    """
    with _reading(log, "a SkyScan log"):
        text = log.read_bytes().decode("latin-1")
    section = ""
    found: dict[tuple[str, str], float] = {}
    for line in text.splitlines():
        s = line.strip()
        if s.startswith("[") and "]" in s:
            section = re.sub(r"\s+", "", s[1: s.index("]")]).lower()
            continue
        if "=" not in s:
            continue
        key, val = s.split("=", 1)
        k = re.sub(r"\s+", "", key).lower().replace("\u00b5", "u").replace("\u03bc", "u")
        if k not in ("pixelsize(um)", "imagepixelsize(um)"):
            continue
        m = _NUMBER.search(val)
        if not m:
            continue
        v = float(m.group(0).replace(",", "."))
        if v > 0 and math.isfinite(v):
            found.setdefault((section, k), v)
    if ("reconstruction", "pixelsize(um)") in found:
        v = found[("reconstruction", "pixelsize(um)")]
        return v * 1e-3, f"[Reconstruction] Pixel Size (um)={v:g}"
    for key_name, label in (("pixelsize(um)", "Pixel Size (um)"),
                            ("imagepixelsize(um)", "Image Pixel Size (um)")):
        for (sec, k), v in found.items():
            if k == key_name:
                return v * 1e-3, f"[{sec}] {label}={v:g}"
    return None, ""


def _read_skyscan(folder: Path, user: Spacing | None, log: Path | None = None) -> Volume:
    """A Bruker SkyScan reconstruction folder: *_recNNNN slices and the _rec.log."""
    files = _visible_files(folder)
    slices = []
    for f in files:
        m = _SKYSCAN_SLICE.match(f.name)
        if m:
            slices.append((int(m.group("num")), m.group("prefix"), f))
    if not slices:
        raise InputError(f"{folder}: no SkyScan slices (files named *_recNNNN.bmp/png/jpg/tif)",
                         "give the reconstruction folder holding the slices")
    prefixes = {p.lower() for _, p, _ in slices}
    exts = {f.suffix.lower().replace("jpeg", "jpg").replace("tiff", "tif")
            for _, _, f in slices}
    if len(prefixes) > 1 or len(exts) > 1:
        raise InputError(
            f"{folder}: slices of several reconstructions or formats "
            f"(names {sorted(prefixes)}, types {sorted(exts)})",
            "keep the slices of one reconstruction, in one image format, in the folder")
    slices.sort(key=lambda t: (t[0], _natural_key(t[2].name)))
    paths = [f for _, _, f in slices]
    prefix = slices[0][1]

    if log is None:
        logs = [f for f in files if f.suffix.lower() == ".log"]
        by_name = {f.name.lower(): f for f in logs}
        rec_logs = [f for f in logs if f.name.lower().endswith("_rec.log")]
        if f"{prefix.lower()}_rec.log" in by_name:
            log = by_name[f"{prefix.lower()}_rec.log"]
        elif f"{prefix.lower()}.log" in by_name:
            log = by_name[f"{prefix.lower()}.log"]
        elif len(rec_logs) == 1:
            log = rec_logs[0]
        elif len(logs) == 1:
            log = logs[0]
        elif len(logs) > 1 and user is None:
            raise InputError(
                f"{folder}: several log files and none named {prefix}_rec.log: "
                + ", ".join(sorted(f.name for f in logs)),
                "keep only the reconstruction log in the folder, or " + _VOXEL_FIX)
    header, line = (None, "")
    if log is not None:
        size, line = _skyscan_pixel_size_mm(log)
        header = (size, size, size) if size else None
    hint = "" if log else " (no SkyScan .log file in the folder)"
    if log and not header:
        hint = f" ({log.name} has no 'Pixel Size (um)=' line)"
    _choose_spacing(folder, header, user, "skyscan", hint)  # fail before reading slices

    ext = paths[0].suffix.lower()
    if ext in _TIFF_EXT:
        import tifffile

        read = tifffile.imread
    else:
        import SimpleITK as sitk

        def read(f: Path) -> np.ndarray:
            return sitk.GetArrayFromImage(sitk.ReadImage(str(f)))

    arr = _stack_slices(paths, read, "a SkyScan slice")
    meta = {"files": len(paths), "log": str(log) if log else None, "log_line": line}
    return _finish(arr, folder, "skyscan", header, user, found_in="log",  # type: ignore
                   meta=meta)


# --------------------------------------------------------------------------- MATLAB


def _choose_variable(path: Path, shapes: dict[str, tuple[int, ...]],
                     variable: str | None) -> str:
    """The variable to read: the named one, or the only 3-D array."""
    three_d = [n for n, s in shapes.items() if len(s) == 3]
    listing = ", ".join(f"{n} {'x'.join(map(str, shapes[n]))}" for n in three_d) or "none"
    if variable is not None:
        if variable not in shapes:
            raise InputError(f"{path}: no numeric variable {variable!r}; 3-D arrays in the "
                             f"file: {listing}", "pass one of them with --variable NAME")
        if len(shapes[variable]) != 3:
            raise InputError(
                f"{path}: variable {variable!r} has shape {shapes[variable]}, not 3-D",
                f"pass a 3-D array with --variable NAME (3-D arrays: {listing})")
        return variable
    if len(three_d) == 1:
        return three_d[0]
    if not three_d:
        raise InputError(f"{path}: the file holds no 3-D numeric array",
                         "save the volume as a 3-D numeric array")
    raise InputError(f"{path}: several 3-D arrays in the file: {listing}",
                     "choose one with --variable NAME")


def _mat_spacing(path: Path, values: dict[str, np.ndarray]) -> Spacing | None:
    """Voxel size from an optional ``voxel_size_mm``-like variable (1 or 3 values)."""
    for name, arr in values.items():
        factor = _MAT_SPACING_VARS[name.lower()]
        v = np.asarray(arr, dtype=float).ravel()
        if v.size == 1:
            v = np.repeat(v, 3)
        if v.size != 3 or not np.all(np.isfinite(v) & (v > 0)):
            raise InputError(f"{path}: variable {name!r} = {arr!r} is not a valid voxel size",
                             _VOXEL_FIX)
        return tuple(float(x) * factor for x in v)  # type: ignore[return-value]
    return None


def _read_mat(path: Path, user: Spacing | None, variable: str | None) -> Volume:
    """MATLAB .mat, v5 (scipy) or v7.3 (HDF5 via h5py)."""
    import h5py

    with _reading(path, "a MATLAB .mat file"):
        is_h5 = h5py.is_hdf5(str(path))
    if is_h5:
        arr, name, header = _read_mat73(path, user, variable)
    else:
        import scipy.io as sio

        with _reading(path, "a MATLAB .mat file"):
            info = sio.whosmat(str(path))
        shapes = {n: tuple(s) for n, s, cls in info if cls in _MAT_NUMERIC}
        classes = {n: cls for n, _, cls in info}
        name = _choose_variable(path, shapes, variable)
        sp_names = [n for n in shapes if n.lower() in _MAT_SPACING_VARS]
        with _reading(path, "a MATLAB .mat file"):
            loaded = sio.loadmat(str(path), variable_names=sp_names) if sp_names else {}
        header = _mat_spacing(path, {n: loaded[n] for n in sp_names if n in loaded})
        _choose_spacing(path, header, user, "MATLAB")
        with _reading(path, "a MATLAB .mat file"):
            arr = sio.loadmat(str(path), variable_names=[name])[name]
        if classes[name] == "logical":  # scipy returns MATLAB logicals as uint8
            arr = arr.astype(bool)
    return _finish(arr, path, "mat", header, user, meta={"variable": name})


def _read_mat73(path: Path, user: Spacing | None, variable: str | None
                ) -> tuple[np.ndarray, str, Spacing | None]:
    """A v7.3 .mat: HDF5 datasets stored column-major, so transposed back here."""
    import h5py

    with _reading(path, "a MATLAB v7.3 .mat file"), h5py.File(path, "r") as h5:
        shapes: dict[str, tuple[int, ...]] = {}
        classes: dict[str, str] = {}
        for n, obj in h5.items():
            if n.startswith("#") or not isinstance(obj, h5py.Dataset):
                continue
            cls = obj.attrs.get("MATLAB_class", b"")
            cls = cls.decode() if isinstance(cls, bytes) else str(cls)
            if "MATLAB_empty" in obj.attrs or (cls and cls not in _MAT_NUMERIC):
                continue
            if obj.dtype.kind not in "biuf":
                continue
            shapes[n] = tuple(reversed(obj.shape))  # MATLAB's size() order
            classes[n] = cls
        name = _choose_variable(path, shapes, variable)
        sp = {n: np.asarray(h5[n][()]) for n in shapes if n.lower() in _MAT_SPACING_VARS}
        header = _mat_spacing(path, sp)
        _choose_spacing(path, header, user, "MATLAB")
        arr = np.ascontiguousarray(h5[name][()].T)
        if classes[name] == "logical":
            arr = arr.astype(bool)
    return arr, name, header


# --------------------------------------------------------------------------- NumPy


def _read_npy(path: Path, user: Spacing | None) -> Volume:
    """A .npy array, axes taken as [z, y, x]; the voxel size must come from the caller."""
    with _reading(path, "a NumPy .npy file"):
        arr = np.load(path, mmap_mode="r", allow_pickle=False)
    if arr.dtype.kind not in "biuf":
        raise InputError(f"{path}: array of type {arr.dtype} is not numeric",
                         "save a numeric or boolean 3-D array")
    _check_3d(arr, path)
    _choose_spacing(path, None, user, "NumPy")
    with _reading(path, "a NumPy .npy file"):
        data = np.array(arr)
    del arr
    return _finish(data, path, "npy", None, user)

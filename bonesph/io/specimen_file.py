"""One self-describing HDF5 file per particle specimen.

Layout (format ``bonesph-specimen``, version 1)::

    /                       attrs: format, format_version, bonesph_version,
                                   spacing_mm (3), bone_box_mm (2, 3), materials,
                                   provenance (JSON: source, command, settings,
                                   morphometry, created)
    /particles/positions    float64 (n, 3)  particle centres x, y, z [mm]
    /particles/volumes      float64 (n,)    [mm^3]
    /particles/material_id  uint8   (n,)    0 bone, 1 resin
    /particles/bone_fraction float32 (n,)   bone voxel fraction of the pooling group
    /particles/lattice_index int32  (n, 3)  i, j, k with position = (index + 0.5) * spacing

Any HDF5 tool (h5dump, HDFView, h5py, MATLAB's h5read) reads it.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from bonesph import __version__
from bonesph.errors import InputError
from bonesph.io.atomic import atomic_path
from bonesph.specimen.model import MATERIAL_NAMES, Specimen

__all__ = ["save_specimen", "load_specimen", "FORMAT_NAME"]

FORMAT_NAME = "bonesph-specimen"
FORMAT_VERSION = 1


def save_specimen(path: str | Path, specimen: Specimen) -> Path:
    """Write ``specimen`` to an HDF5 file, atomically (temporary name, then rename).

    Returns:
        The path written.
    """
    import h5py

    path = Path(path)
    with atomic_path(path) as tmp:
        with h5py.File(tmp, "w") as f:
            f.attrs["format"] = FORMAT_NAME
            f.attrs["format_version"] = FORMAT_VERSION
            f.attrs["bonesph_version"] = __version__
            f.attrs["spacing_mm"] = np.asarray(specimen.spacing_mm, dtype=np.float64)
            f.attrs["bone_box_mm"] = np.asarray(specimen.bone_box_mm, dtype=np.float64)
            f.attrs["materials"] = json.dumps(list(MATERIAL_NAMES))
            f.attrs["provenance"] = json.dumps(specimen.provenance, default=_jsonable)
            g = f.create_group("particles")
            opts = dict(compression="gzip", compression_opts=4, shuffle=True)
            g.create_dataset("positions", data=specimen.positions, **opts)
            g.create_dataset("volumes", data=specimen.volumes, **opts)
            g.create_dataset("material_id", data=specimen.material_ids, **opts)
            g.create_dataset("bone_fraction", data=specimen.bone_fraction, **opts)
            g.create_dataset("lattice_index", data=specimen.lattice_index, **opts)
    return path


def load_specimen(path: str | Path) -> Specimen:
    """Read a specimen written by :func:`save_specimen`.

    Raises:
        InputError: a missing file, or a file that is not a bonesph specimen.
    """
    import h5py

    path = Path(path)
    if not path.is_file():
        raise InputError(f"specimen file {path} does not exist",
                         "make one with `bonesph specimen synthetic` or `bonesph specimen from-scan`")
    try:
        with h5py.File(path, "r") as f:
            if f.attrs.get("format") != FORMAT_NAME:
                raise InputError(f"{path} is an HDF5 file but not a bonesph specimen",
                                 "give a file written by `bonesph specimen ...`")
            g = f["particles"]
            return Specimen(
                positions=g["positions"][...], volumes=g["volumes"][...],
                material_ids=g["material_id"][...], bone_fraction=g["bone_fraction"][...],
                lattice_index=g["lattice_index"][...],
                spacing_mm=tuple(float(v) for v in f.attrs["spacing_mm"]),
                bone_box_mm=tuple(tuple(float(v) for v in row) for row in f.attrs["bone_box_mm"]),
                provenance=json.loads(f.attrs["provenance"]),
            )
    except OSError as exc:
        raise InputError(f"{path} is not a readable HDF5 specimen file ({exc})",
                         "give a file written by `bonesph specimen ...`") from exc


def _jsonable(obj):
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, (tuple, set)):
        return list(obj)
    if isinstance(obj, Path):
        return str(obj)
    raise TypeError(f"cannot store {type(obj).__name__} in the provenance")

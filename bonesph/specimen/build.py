"""The whole journey scan -> specimen, as one function the CLI and the API share.

Steps: read (voxel size from the header, log or user) -> optional crop -> segmentation
(window or Otsu) -> morphometry of the segmented volume -> pooling into particles ->
resin jacket. Segmentation and pooling run slab by slab, so a study-size scan is never
held twice in memory.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np

from bonesph import __version__
from bonesph.errors import InputError
from bonesph.io.volume import Volume
from bonesph.morphometry.metrics import Morphometry
from bonesph.specimen.model import Specimen
from bonesph.specimen.particles import specimen_from_grid
from bonesph.specimen.pooling import pool_groups
from bonesph.specimen.segmentation import Segmentation, crop, resolve_segmentation, window_mask

__all__ = ["PoolingOptions", "specimen_from_volume", "specimen_from_scan", "MORPHOMETRY_VOXEL_LIMIT"]

# Above this many voxels the morphometry of the full scan is skipped unless forced: the two
# distance transforms need about 40 bytes per voxel (a 300 M voxel scan ~ 12 GB).
MORPHOMETRY_VOXEL_LIMIT = 150_000_000


@dataclass(frozen=True, kw_only=True)
class PoolingOptions:
    """Voxels -> particles settings (the study's defaults).

    Attributes:
        group: voxels per pooling group edge (study: 8).
        fill_fraction: bone fraction above which a group becomes a particle (study: 0.5).
        resin_mm: resin jacket thickness on the four sides [mm] (0: none).
        resin_bottom: also a resin layer under the bottom face.
    """

    group: int = 8
    fill_fraction: float = 0.5
    resin_mm: float = 0.0
    resin_bottom: bool = False


def specimen_from_volume(volume: Volume, seg: Segmentation, options: PoolingOptions, *,
                         morphometry: Morphometry | None = None, provenance: dict | None = None,
                         progress: Callable[[int, int], None] | None = None,
                         annotate: Callable[[Volume, Segmentation], dict] | None = None) -> Specimen:
    """Pool a (greyscale or binary) volume into a specimen.

    Args:
        volume: the scan or synthetic volume.
        seg: the resolved segmentation (binary data use method 'binary').
        options: pooling and jacket settings.
        morphometry: stored in the provenance when given.
        provenance: extra provenance (command line, source).
        progress: called as progress(done, total) per pooled slab.
        annotate: called with the volume and segmentation; what it returns joins the
            provenance (e.g. the partial-volume exponent measured on the voxels).
    """
    t0 = time.perf_counter()
    grid = pool_groups(volume.data, volume.spacing_mm, options.group,
                       to_mask=lambda slab: window_mask(slab, seg), progress=progress)
    prov = {
        "source": volume.source,
        "voxel_size_mm": list(volume.spacing_mm),
        "voxel_size_from": volume.metadata.get("voxel_size_from", "unknown"),
        "volume_shape_zyx": list(volume.shape),
        "segmentation": {"method": seg.method, "lo": float(seg.lo), "hi": float(seg.hi)},
        "bonesph_version": __version__,
        "created": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
    }
    for key in ("format", "crop_xyz", "generator"):
        if key in volume.metadata:
            prov[key] = volume.metadata[key]
    if morphometry is not None:
        prov["morphometry"] = morphometry.as_dict()
    prov.update(provenance or {})
    if annotate is not None:
        prov.update(annotate(volume, seg))
    spec = specimen_from_grid(grid, fill_fraction=options.fill_fraction, resin_mm=options.resin_mm,
                              resin_bottom=options.resin_bottom, provenance=prov)
    spec.provenance["pooling_seconds"] = round(time.perf_counter() - t0, 3)
    return spec


def specimen_from_scan(path: str | Path, *, window: tuple[float, float] | None = None, otsu: bool = False,
                       density_window: tuple[float, float] | None = None,
                       threshold: float | None = None,
                       options: PoolingOptions = PoolingOptions(), voxel_size_mm=None,
                       variable: str | None = None, crop_box=None, with_morphometry: bool | None = None,
                       provenance: dict | None = None,
                       progress: Callable[[int, int], None] | None = None,
                       annotate: Callable[[Volume, Segmentation], dict] | None = None,
                       ) -> tuple[Specimen, Morphometry | None]:
    """Read a scan and turn it into a specimen.

    Args:
        path: volume file or slice folder (any format of :func:`bonesph.io.readers.read_volume`).
        window: (lo, hi) greyscale bone window, inclusive.
        density_window: the window in mg HA/cm^3 instead (a scan whose header carries a
            density calibration: Scanco AIM/ISQ).
        otsu: segment by Otsu's threshold instead.
        threshold: bone = grey value >= threshold instead.
        options: pooling and jacket settings.
        voxel_size_mm: overrides or supplies the voxel size [mm].
        variable: variable name in a MATLAB file.
        crop_box: (x0, y0, z0, x1, y1, z1) voxel indices of the volume of interest.
        with_morphometry: measure the segmented volume; None = only below
            :data:`MORPHOMETRY_VOXEL_LIMIT` voxels.
        provenance: extra provenance (command line).
        progress: pooling progress callback.
        annotate: as for :func:`specimen_from_volume`.

    Returns:
        (specimen, morphometry or None).
    """
    from bonesph.io.readers import read_volume

    volume = crop(read_volume(path, voxel_size_mm=voxel_size_mm, variable=variable), crop_box)
    if density_window is not None:  # mg HA/cm^3 -> the file's values, through its calibration
        from bonesph.specimen.segmentation import native_window

        if window is not None:
            raise InputError("both a window and a density window were given", "give one of them")
        window = native_window(volume, *density_window)
    seg = resolve_segmentation(volume, window=window, otsu=otsu, threshold=threshold)
    morph = None
    if with_morphometry is None:
        with_morphometry = int(np.prod(volume.shape)) <= MORPHOMETRY_VOXEL_LIMIT
    if with_morphometry:
        from bonesph.morphometry.metrics import measure
        from bonesph.specimen.segmentation import segment

        morph = measure(segment(volume, seg).data, volume.spacing_mm, source=volume.source)
    else:
        _check_not_degenerate(volume, seg)
    spec = specimen_from_volume(volume, seg, options, morphometry=morph, provenance=provenance,
                                progress=progress, annotate=annotate)
    return spec, morph


def _check_not_degenerate(volume: Volume, seg: Segmentation) -> None:
    """Empty / all-bone check slab by slab (without holding a full mask)."""
    n_bone = 0
    step = 16
    for k in range(0, volume.shape[0], step):
        n_bone += int(np.count_nonzero(window_mask(np.asarray(volume.data[k:k + step]), seg)))
    if n_bone == 0:
        raise InputError(f"{volume.source}: the segmentation contains no bone voxels",
                         "widen the window (--window LO HI) or use --otsu")
    if n_bone == int(np.prod(volume.shape)):
        raise InputError(f"{volume.source}: the segmentation is all bone",
                         "raise the lower bound of the window or use --otsu")

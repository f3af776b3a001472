"""Greyscale volume -> bone mask: a fixed window (the study's 75-255 on 8 bit) or Otsu.

Both work slab by slab on request (:func:`window_mask` on any array view), so a
study-size scan (664 x 664 x 1264 voxels, memory-mapped) is never held as a second
full-size array.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from bonesph.errors import InputError
from bonesph.io.volume import Volume

__all__ = ["Segmentation", "otsu_threshold", "window_mask", "resolve_segmentation", "segment", "crop", "native_window"]


@dataclass(frozen=True, kw_only=True)
class Segmentation:
    """How bone is told from marrow: bone = lo <= value <= hi.

    Attributes:
        lo: lowest greyscale value counted as bone (inclusive).
        hi: highest greyscale value counted as bone (inclusive).
        method: 'window', 'threshold', 'otsu' or 'binary' (already segmented input).
    """

    lo: float
    hi: float
    method: str = "window"


def otsu_threshold(data: np.ndarray, bins: int = 256) -> float:
    """Otsu's threshold: the grey level maximising the between-class variance.

    sigma_b^2(t) = w0(t) w1(t) (mu0(t) - mu1(t))^2 (Otsu 1979, IEEE Trans SMC 9:62).
    Integer data up to 16 bit use one bin per grey level; other data ``bins`` bins.

    Args:
        data: greyscale values, any shape.
        bins: number of histogram bins for non-integer data.

    Returns:
        The threshold t: voxels with value > t are the bright class (bone).
    """
    flat = np.asarray(data).ravel()
    if np.issubdtype(flat.dtype, np.integer) and flat.dtype.itemsize <= 2:
        lo = int(flat.min())
        hist = np.bincount((flat.astype(np.int64) - lo)).astype(np.float64)
        centres = lo + np.arange(hist.size, dtype=np.float64)
    else:
        hist, edges = np.histogram(flat, bins=bins)
        hist = hist.astype(np.float64)
        centres = 0.5 * (edges[:-1] + edges[1:])
    w0 = np.cumsum(hist)
    w1 = w0[-1] - w0
    m0 = np.cumsum(hist * centres)
    mu0 = np.divide(m0, w0, out=np.zeros_like(m0), where=w0 > 0)
    mu1 = np.divide(m0[-1] - m0, w1, out=np.zeros_like(m0), where=w1 > 0)
    between = w0 * w1 * (mu0 - mu1) ** 2
    k = int(np.argmax(between[:-1])) if hist.size > 1 else 0
    return float(centres[k])


def window_mask(data: np.ndarray, seg: Segmentation) -> np.ndarray:
    """Bone mask of ``data`` (any shape) for a resolved segmentation."""
    if seg.method == "binary":
        return np.asarray(data, dtype=bool)
    return (data >= seg.lo) & (data <= seg.hi)


def check_one_segmentation(window, otsu: bool, threshold) -> None:
    """Refuse more than one of --window, --otsu and --threshold (before any file is read).

    Raises:
        InputError: two or three of them were given.
    """
    given = [name for name, v in (("--window", window), ("--otsu", otsu or None), ("--threshold", threshold))
             if v is not None]
    if len(given) > 1:
        raise InputError(f"{' and '.join(given)} were both given", "choose one way to segment")


def native_window(volume: Volume, lo_mg_ha: float, hi_mg_ha: float) -> tuple[float, float]:
    """A window given in mg HA/cm^3 as the scan's native values, through the density
    calibration its header carries (Scanco AIM/ISQ: native = (density - intercept) / slope).

    Raises:
        InputError: the volume has no density calibration.
    """
    cal = volume.metadata.get("density_calibration")
    if not cal:
        raise InputError(f"{volume.source}: the file carries no density calibration, so a window in mg HA/cm^3 "
                         "cannot be turned into its values",
                         "give the window in the file's own values (--window LO HI)")
    m, b = float(cal["slope"]), float(cal["intercept"])
    lo, hi = sorted(((float(lo_mg_ha) - b) / m, (float(hi_mg_ha) - b) / m))
    return lo, hi


def resolve_segmentation(volume: Volume, *, window: tuple[float, float] | None = None,
                         otsu: bool = False, threshold: float | None = None) -> Segmentation:
    """Turn the user's choice into a concrete window, checking it against the data.

    Every command that segments a volume reads its --window / --otsu / --threshold
    through here, so they all accept the same choices and give the same messages.

    Args:
        volume: the scan.
        window: (lo, hi) inclusive greyscale bounds of bone.
        otsu: pick the threshold by Otsu's method (bone = above it).
        threshold: bone = grey value >= T (the window T..max).

    Raises:
        InputError: more than one choice, or none for greyscale data, a window or
            threshold outside the data range, or a reversed window.
    """
    check_one_segmentation(window, otsu, threshold)
    if volume.is_binary:
        return Segmentation(lo=1, hi=1, method="binary")
    data = volume.data
    dmin, dmax = float(data.min()), float(data.max())
    if threshold is not None:
        t = float(threshold)
        if t > dmax:
            raise InputError(f"--threshold {t:g} is above the largest value {dmax:g} of {volume.source}",
                             "choose a threshold inside the data range, or use --otsu")
        return Segmentation(lo=t, hi=dmax, method="threshold")
    if otsu:
        t = otsu_threshold(data)
        return Segmentation(lo=np.nextafter(t, np.inf) if not np.issubdtype(data.dtype, np.integer) else t + 1,
                            hi=dmax, method="otsu")
    if window is None:
        if dmin == 0 and dmax > 0 and np.all((data == 0) | (data == dmax)):
            # Two-level data (0/1, 0/255): already segmented, bone = the non-zero level.
            return Segmentation(lo=dmax, hi=dmax, method="window")
        raise InputError(
            f"{volume.source}: greyscale data (range {dmin:g}-{dmax:g}) need a segmentation",
            "pass --threshold T, --window LO HI (the study used --window 75 255 on 8-bit scans) or --otsu",
        )
    lo, hi = float(window[0]), float(window[1])
    if lo > hi:
        raise InputError(f"--window {lo:g} {hi:g}: the lower bound is above the upper one",
                         "give the window as LO HI with LO <= HI")
    if lo > dmax or hi < dmin:
        raise InputError(
            f"--window {lo:g} {hi:g} lies outside the data range {dmin:g}-{dmax:g} of {volume.source}",
            "choose a window inside the data range, or use --otsu",
        )
    return Segmentation(lo=lo, hi=hi, method="window")


def segment(volume: Volume, seg: Segmentation) -> Volume:
    """Binary bone volume (bool data) of a greyscale volume; checks it is not degenerate.

    Raises:
        InputError: an empty or all-bone segmentation.
    """
    mask = window_mask(volume.data, seg)
    n = int(np.count_nonzero(mask))
    if n == 0:
        raise InputError(f"{volume.source}: the segmentation ({seg.method} {seg.lo:g}-{seg.hi:g}) "
                         "contains no bone voxels", "widen the window (--window LO HI) or use --otsu")
    if n == mask.size:
        raise InputError(f"{volume.source}: the segmentation ({seg.method} {seg.lo:g}-{seg.hi:g}) "
                         "is all bone", "raise the lower bound of the window or use --otsu")
    md = dict(volume.metadata, segmentation={"method": seg.method, "lo": seg.lo, "hi": seg.hi})
    return volume.with_data(mask, metadata=md)


def crop(volume: Volume, box: tuple[int, int, int, int, int, int] | None) -> Volume:
    """Crop to a box of voxel indices (x0, y0, z0, x1, y1, z1), half-open, as a view.

    Raises:
        InputError: a box outside the volume or empty.
    """
    if box is None:
        return volume
    x0, y0, z0, x1, y1, z1 = (int(b) for b in box)
    nz, ny, nx = volume.shape
    if not (0 <= x0 < x1 <= nx and 0 <= y0 < y1 <= ny and 0 <= z0 < z1 <= nz):
        raise InputError(
            f"crop box x {x0}:{x1}, y {y0}:{y1}, z {z0}:{z1} does not fit the volume "
            f"(x 0:{nx}, y 0:{ny}, z 0:{nz} voxels)",
            "give --crop X0 Y0 Z0 X1 Y1 Z1 in voxel indices inside the volume, X0 < X1 etc.",
        )
    origin = tuple(o + i * s for o, i, s in zip(volume.origin_mm, (z0, y0, x0), volume.spacing_mm))
    md = dict(volume.metadata, crop_xyz=[x0, y0, z0, x1, y1, z1])
    return volume.with_data(volume.data[z0:z1, y0:y1, x0:x1], origin_mm=origin, metadata=md)

"""Local thickness by maximal inscribed spheres (Hildebrand & Ruegsegger 1997).

The local thickness at a point x of a structure X is the diameter of the largest sphere
that contains x and fits inside X:

    tau(x) = 2 max{ r : x in sph(p, r) subset X, p in X }

Discretisation used here (voxel centres, spacing s along each axis):

1. d(p) is the Euclidean distance from the centre of voxel p to the centre of the nearest
   voxel outside X (``scipy.ndimage.distance_transform_edt`` with the physical spacing).
   Every voxel whose centre lies strictly within d(p) of p belongs to X.
2. The sphere of p is redundant when a neighbour q has d(q) >= d(p) + |p - q|: it then
   lies inside the sphere of q (triangle inequality), so only the remaining *distance
   ridge* is painted. This reduction is exact, not an approximation.
3. Each ridge sphere paints tau = 2 d(p) onto the voxels whose centres lie strictly inside
   it; the thickness map keeps the maximum. The sphere reaches the centres of the nearest
   outside voxels, so a plate of T voxels measures T (even T) or T + 1 (odd T) voxels, and
   a voxel-centred rod or ball of diameter D within one voxel of D. (Subtracting one
   voxel, tau = 2 d - s, is exact for odd plates but 1-2 voxels low on rods and balls
   placed off the grid; 2 d has the smaller worst case, measured in the tests.)

Outside the volume the structure is taken to continue (no padding): a strut cut by the
volume of interest is not measured thinner than it is.

The painting kernel is compiled with Numba and runs in parallel over z-slabs, each slab
written by one thread only (no races). :func:`local_thickness_reference` is the plain
NumPy oracle it is tested against.

:func:`mean_local_thickness` gives the mean over the structure (Tb.Th, Tb.Sp) slab by slab
for volumes too large to hold the distance map and the thickness map whole (the study's
664 x 664 x 1264 scans): each slab's distance transform is computed on the slab grown by
a margin, and is exact where every distance is no larger than the distance to the cut
(the structure is taken to continue past a cut, so a cut can only lengthen a distance;
the margin grows to the largest distance read until the check passes); the ridge of each slab is kept (cut rows
may add redundant spheres, which paint nothing new), then each slab is painted from the
ridge spheres that reach it. The same number as ``local_thickness(mask)[mask].mean()``
up to the order of summation.
"""

from __future__ import annotations

import numpy as np

__all__ = ["local_thickness", "local_thickness_reference", "distance_ridge", "mean_local_thickness"]


def _edt(mask: np.ndarray, spacing_mm: tuple[float, float, float]) -> np.ndarray:
    """Distance from each True voxel to the nearest False voxel centre [mm], float64.

    float64 because the painting test |x - p| < d(p) must not turn true on the boundary
    voxel itself through rounding.
    """
    from scipy.ndimage import distance_transform_edt

    return distance_transform_edt(mask, sampling=spacing_mm)


def distance_ridge(dist: np.ndarray, spacing_mm: tuple[float, float, float]):
    """Centres and radii of the spheres that are not inside a neighbour's sphere.

    Args:
        dist: distance map [mm], shape (nz, ny, nx), 0 outside the structure.
        spacing_mm: voxel size along (z, y, x) [mm].

    Returns:
        (idx, radius): voxel indices, int32 shape (m, 3) in [z, y, x] order sorted by z,
        and sphere radii d(p) [mm], float64 shape (m,).
    """
    from bonesph.morphometry._kernels import ridge_flags

    sz, sy, sx = (float(s) for s in spacing_mm)
    keep = ridge_flags(dist, sz, sy, sx)
    idx = np.argwhere(keep).astype(np.int32)  # raster order: sorted by z
    return idx, dist[keep]


def local_thickness(mask: np.ndarray, spacing_mm: tuple[float, float, float]) -> np.ndarray:
    """Local thickness map of a binary structure.

    Args:
        mask: True inside the structure, shape (nz, ny, nx).
        spacing_mm: voxel size along (z, y, x) [mm].

    Returns:
        Thickness tau(x) [mm] (sphere diameter), float32 shape (nz, ny, nx); 0 outside
        the structure.
    """
    from bonesph.morphometry._kernels import paint_spheres

    mask = np.asarray(mask, dtype=bool)
    dist = _edt(mask, spacing_mm)
    idx, radius = distance_ridge(dist, spacing_mm)
    out = np.zeros(mask.shape, dtype=np.float32)
    if idx.shape[0] == 0:
        return out
    sz, sy, sx = (float(s) for s in spacing_mm)
    paint_spheres(out, idx, radius, sz, sy, sx)
    return out


def local_thickness_reference(mask: np.ndarray, spacing_mm: tuple[float, float, float]) -> np.ndarray:
    """Brute-force NumPy local thickness with the same discretisation (small volumes only).

    Paints the sphere of *every* structure voxel (no ridge reduction), so it also checks
    that the ridge reduction loses nothing.
    """
    mask = np.asarray(mask, dtype=bool)
    dist = _edt(mask, spacing_mm)
    out = np.zeros(mask.shape, dtype=np.float32)
    grid = np.indices(mask.shape).reshape(3, -1).T.astype(np.float64) * np.asarray(spacing_mm)
    for p in np.argwhere(mask):
        r = float(dist[tuple(p)])
        d2 = ((grid - p * np.asarray(spacing_mm)) ** 2).sum(axis=1).reshape(mask.shape)
        inside = d2 < r * r * (1.0 - 1e-9)  # same strict test as the compiled kernel
        np.maximum(out, np.where(inside, np.float32(2 * r), 0).astype(np.float32), out=out)
    return out


def mean_local_thickness(mask: np.ndarray, spacing_mm: tuple[float, float, float], *, invert: bool = False,
                         slab: int = 64, margin: int = 16, progress=None) -> float:
    """Mean local thickness [mm] over the structure (``mask``, or its complement with
    ``invert``: the marrow for Tb.Sp), computed slab by slab (module docstring).

    Args:
        mask: True = bone, shape (nz, ny, nx); never copied whole.
        spacing_mm: voxel size along (z, y, x) [mm].
        invert: measure the complement of ``mask``.
        slab: rows along z per slab.
        margin: first margin [rows] of each slab's distance transform (grown as needed).
        progress: called as progress(done, total) over the 2 x slabs of the two passes.

    Returns:
        The mean of tau over the structure's voxels [mm] (nan when it has none).
    """
    from bonesph.morphometry._kernels import paint_spheres, ridge_flags

    nz, ny, nx = mask.shape
    sz, sy, sx = (float(s) for s in spacing_mm)
    starts = list(range(0, nz, max(int(slab), 1)))
    total_steps = 2 * len(starts)
    idx_parts, r_parts = [], []
    count = 0
    m = max(int(margin), 1)
    for k, z0 in enumerate(starts):
        z1 = min(z0 + slab, nz)
        while True:
            a, b = max(0, z0 - 1 - m), min(nz, z1 + 1 + m)
            region = np.asarray(mask[a:b], dtype=bool)
            if invert:
                region = ~region
            dist = _edt(region, spacing_mm)
            lo, hi = max(0, z0 - 1), min(nz, z1 + 1)  # the rows the slab's ridge reads
            row_max = dist[lo - a:hi - a].reshape(hi - lo, -1).max(axis=1)
            rows = np.arange(lo, hi)
            ok = True
            if a > 0:  # a cut below: exact where d <= the distance to the first missing row
                ok &= bool(np.all(row_max <= (rows - a + 1) * sz))
            if b < nz:
                ok &= bool(np.all(row_max <= (b - rows) * sz))
            if ok:
                break
            # grow the margin to the largest distance the slab reads (then check again)
            m = max(m + 1, int(np.ceil(float(row_max.max()) / sz)) + 2)
        count += int(np.count_nonzero(region[z0 - a:z1 - a]))
        keep = ridge_flags(dist, sz, sy, sx)[z0 - a:z1 - a]
        idx = np.argwhere(keep).astype(np.int32)
        r_parts.append(dist[z0 - a:z1 - a][keep])
        idx[:, 0] += z0
        idx_parts.append(idx)
        del dist, region, keep
        if progress is not None:
            progress(k + 1, total_steps)
    if count == 0:
        return float("nan")
    idx_all = np.concatenate(idx_parts)
    r_all = np.concatenate(r_parts)
    del idx_parts, r_parts
    rmax = float(r_all.max()) if r_all.size else 0.0
    reach = int(np.ceil(rmax / sz)) + 1
    zc = idx_all[:, 0]
    total = 0.0
    for k, z0 in enumerate(starts):
        z1 = min(z0 + slab, nz)
        lo, hi = np.searchsorted(zc, z0 - reach), np.searchsorted(zc, z1 + reach)
        out = np.zeros((z1 - z0, ny, nx), dtype=np.float32)
        if hi > lo:
            sub = idx_all[lo:hi].copy()
            sub[:, 0] -= z0
            paint_spheres(out, sub, r_all[lo:hi], sz, sy, sx)
        total += float(out.sum(dtype=np.float64))  # tau is 0 outside the structure
        if progress is not None:
            progress(len(starts) + k + 1, total_steps)
    return total / count

"""Local thickness by maximal inscribed spheres (Hildebrand & Ruegsegger 1997).

The local thickness at a point x of a structure X is the diameter of the largest sphere
that contains x and fits inside X:

    tau(x) = 2 max{ r : x in sph(p, r) subset X, p in X }

Discretisation used here (voxel centres, spacing s along each axis):

1. d(p) is the Euclidean distance from the centre of voxel p to the centre of the nearest
   voxel outside X (``scipy.ndimage.distance_transform_edt`` with the physical spacing).
   Every voxel whose centre lies strictly within d(p) of p belongs to X.
2. The sphere of p is redundant when the voxel centres it paints are all painted by the
   sphere of a nearby voxel q with a larger radius, so only the remaining *distance
   ridge* is painted. This reduction is exact, not an approximation. On cubic voxels
   (every real scan and the particle models) the test is the discrete one, in integer
   lattice arithmetic: the ball {x : |x - p|^2 < P} (voxel units, P = d(p)^2 an integer)
   shifted by q - p fits in {|x - q|^2 < Q} for Q at least a tabulated Q_min(P, q - p),
   tested for every q within RIDGE_REACH voxels (the 5^3 neighbourhood). It keeps a sixth
   of the voxels and 40-47 % of the painted sphere volume on trabecular bone and marrow,
   where the continuous test d(q) >= d(p) + |p - q| (used on non-cubic voxels) keeps
   nearly all of them (a voxel's distance grows by less than the step unless the step
   points straight away from the nearest outside voxel). Each ridge sphere is painted row
   by row over its exact span (integer square roots).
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

import functools

import numpy as np

__all__ = ["local_thickness", "local_thickness_reference", "distance_ridge", "mean_local_thickness",
           "containment_table", "RIDGE_REACH"]

#: How far the ridge test looks for a containing sphere on cubic voxels (Chebyshev
#: distance, voxels). Measured on specimen-1-like bone at 0.01733 mm (332 x 166 x 166
#: voxels), painted sphere volume left: 0.45 (reach 1), 0.40 (2), 0.40 (3) of the
#: marrow's, the test costing 1x, 3x, 7x; 2 is the cheapest total.
RIDGE_REACH = 2
#: Squared radii [voxels^2] below which the discrete containment test is tabulated (128
#: voxels); past it the sufficient continuous bound is used (exact, removes a little less).
TABLE_P2 = 128 ** 2


def _cubic(spacing_mm) -> bool:
    s = [float(v) for v in spacing_mm]
    return max(s) <= min(s) * (1.0 + 1e-6)


@functools.lru_cache(maxsize=4)
def containment_table(reach: int = RIDGE_REACH, table_p2: int = TABLE_P2):
    """The discrete containment test of the ridge on cubic voxels.

    For every offset e within ``reach`` (classes by sorted |components|: the cubic
    lattice's symmetry) and every squared radius P < ``table_p2``: Q_min(P, e) = 1 + the
    largest |v - e|^2 over the lattice points v with |v|^2 < P, so that the ball of P at p
    lies inside the ball of Q at p + e exactly when Q >= Q_min. The largest is reached with
    every component of v of the sign opposite to e's, so one octant is enumerated.

    Returns:
        (qmin int64 [classes, table_p2], offset_class int64 [reach+1]^3 (-1 at the origin),
        offset_m2 int64 [classes] = |e|^2).
    """
    classes: list[tuple[int, int, int]] = []
    offset_class = -np.ones((reach + 1,) * 3, dtype=np.int64)
    for a in range(reach + 1):
        for b in range(reach + 1):
            for c in range(reach + 1):
                if a + b + c == 0:
                    continue
                key = tuple(sorted((a, b, c), reverse=True))
                if key not in classes:
                    classes.append(key)
                offset_class[a, b, c] = classes.index(key)
    r = int(np.ceil(np.sqrt(table_p2))) + 1
    ax = np.arange(-r, 1, dtype=np.int64)
    vz, vy, vx = (g.ravel() for g in np.meshgrid(ax, ax, ax, indexing="ij"))
    n2 = vz * vz + vy * vy + vx * vx
    sel = n2 < table_p2
    vz, vy, vx, n2 = vz[sel], vy[sel], vx[sel], n2[sel]
    order = np.argsort(n2, kind="stable")
    vz, vy, vx, n2 = vz[order], vy[order], vx[order], n2[order]
    count = np.searchsorted(n2, np.arange(table_p2), side="left")  # lattice points with |v|^2 < P
    qmin = np.zeros((len(classes), table_p2), dtype=np.int64)
    for ci, (ez, ey, ex) in enumerate(classes):
        far = np.maximum.accumulate((vz - ez) ** 2 + (vy - ey) ** 2 + (vx - ex) ** 2)
        has = count > 0
        qmin[ci, has] = far[count[has] - 1] + 1
    m2 = np.array([a * a + b * b + c * c for a, b, c in classes], dtype=np.int64)
    return qmin, offset_class, m2


def _reach(spacing_mm) -> int:
    return RIDGE_REACH if _cubic(spacing_mm) else 1


def _lattice_p2(dist: np.ndarray, voxel_mm: float) -> np.ndarray:
    """Squared distances in voxel units of a distance map [mm], exact integers (int32)."""
    q = np.divide(dist, voxel_mm)
    np.multiply(q, q, out=q)
    np.rint(q, out=q)
    return q.astype(np.int32)


def _distances(mask: np.ndarray, spacing_mm) -> np.ndarray:
    """The distance map the ridge and the painting read: on cubic voxels the squared
    distance in voxel units (int32, exact: :func:`bonesph.morphometry._kernels.edt_squared`),
    otherwise the distance [mm] (float64, :func:`_edt`)."""
    from bonesph.morphometry._kernels import edt_squared

    if _cubic(spacing_mm):
        return edt_squared(np.ascontiguousarray(mask, dtype=bool))
    return _edt(mask, spacing_mm)


def _radius_mm(d: np.ndarray, spacing_mm) -> np.ndarray:
    """Sphere radii [mm] of values of a :func:`_distances` map."""
    if _cubic(spacing_mm):
        return np.sqrt(np.asarray(d, dtype=np.float64)) * float(spacing_mm[0])
    return np.asarray(d, dtype=np.float64)


def _ridge_flags(d: np.ndarray, spacing_mm, rows: tuple[int, int] | None = None) -> np.ndarray:
    """Ridge flags of the rows ``rows`` = (k0, k1) (all rows by default) of a
    :func:`_distances` map."""
    from bonesph.morphometry._kernels import ridge_flags, ridge_flags_lattice

    k0, k1 = rows if rows is not None else (0, d.shape[0])
    if _cubic(spacing_mm):
        qmin, offset_class, m2 = containment_table(RIDGE_REACH, TABLE_P2)
        return ridge_flags_lattice(d, qmin, offset_class, m2, RIDGE_REACH, k0, k1)
    sz, sy, sx = (float(s) for s in spacing_mm)
    return ridge_flags(d, sz, sy, sx, k0, k1)


def _paint(out: np.ndarray, idx: np.ndarray, d: np.ndarray, spacing_mm) -> np.ndarray:
    """Paint tau = 2 r of the spheres (idx sorted by z, d their :func:`_distances` values)
    into ``out`` (zero on entry)."""
    from bonesph.morphometry._kernels import paint_lattice, paint_spheres

    if idx.shape[0] == 0:
        return out
    tau = (2.0 * _radius_mm(d, spacing_mm)).astype(np.float32)
    if _cubic(spacing_mm):
        return paint_lattice(out, idx, d, tau)
    sz, sy, sx = (float(s) for s in spacing_mm)
    return paint_spheres(out, idx, np.asarray(d, dtype=np.float64), sz, sy, sx)


def _check_outside(mask: np.ndarray, *, invert: bool) -> None:
    """A structure that fills the volume has no thickness to measure (it continues past
    the volume's faces)."""
    from bonesph.errors import InputError

    if mask.size and (not np.any(mask) if invert else bool(np.all(mask))):
        raise InputError("the structure fills the volume: there is no voxel outside it to measure its thickness "
                         "against", "check the segmentation (the window or threshold), or crop a volume that holds "
                         "both bone and marrow")


def _edt(mask: np.ndarray, spacing_mm: tuple[float, float, float]) -> np.ndarray:
    """Distance from each True voxel to the nearest False voxel centre [mm], float64
    (scipy.ndimage), on voxels of any shape.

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
    d = _lattice_p2(dist, float(spacing_mm[0])) if _cubic(spacing_mm) else dist
    keep = _ridge_flags(d, spacing_mm)
    idx = np.argwhere(keep).astype(np.int32)  # raster order: sorted by z
    return idx, _radius_mm(d[keep], spacing_mm)


def local_thickness(mask: np.ndarray, spacing_mm: tuple[float, float, float]) -> np.ndarray:
    """Local thickness map of a binary structure.

    Args:
        mask: True inside the structure, shape (nz, ny, nx).
        spacing_mm: voxel size along (z, y, x) [mm].

    Returns:
        Thickness tau(x) [mm] (sphere diameter), float32 shape (nz, ny, nx); 0 outside
        the structure.
    """
    mask = np.asarray(mask, dtype=bool)
    _check_outside(mask, invert=False)
    d = _distances(mask, spacing_mm)
    keep = _ridge_flags(d, spacing_mm)
    idx = np.argwhere(keep).astype(np.int32)  # raster order: sorted by z
    values = d[keep]
    del d, keep
    out = np.zeros(mask.shape, dtype=np.float32)
    return _paint(out, idx, values, spacing_mm)


def local_thickness_reference(mask: np.ndarray, spacing_mm: tuple[float, float, float]) -> np.ndarray:
    """Brute-force NumPy local thickness with the same discretisation (small volumes only).

    Paints the sphere of *every* structure voxel (no ridge reduction), so it also checks
    that the ridge reduction loses nothing.
    """
    mask = np.asarray(mask, dtype=bool)
    dist = _edt(mask, spacing_mm)
    if _cubic(spacing_mm):  # the radius is s sqrt(P), P the squared distance in voxels
        dist = _radius_mm(_lattice_p2(dist, float(spacing_mm[0])), spacing_mm)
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
    _check_outside(mask, invert=invert)
    nz, ny, nx = mask.shape
    sz = float(spacing_mm[0])
    slab = max(int(slab), 1)
    starts = list(range(0, nz, slab))
    total_steps = 2 * len(starts)
    parts = []  # per slab: (voxel indices [z, y, x] sorted by z, their _distances values)
    count = 0
    m = max(int(margin), 1)
    rr = _reach(spacing_mm)  # rows the ridge test reads on either side
    for k, z0 in enumerate(starts):
        z1 = min(z0 + slab, nz)
        while True:
            a, b = max(0, z0 - rr - m), min(nz, z1 + rr + m)
            region = np.asarray(mask[a:b], dtype=bool)
            if invert:
                region = ~region
            dist = _distances(region, spacing_mm)
            lo, hi = max(0, z0 - rr), min(nz, z1 + rr)  # the rows the slab's ridge reads
            row_max = _radius_mm(dist[lo - a:hi - a].reshape(hi - lo, -1).max(axis=1), spacing_mm)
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
        del region
        keep = _ridge_flags(dist, spacing_mm, rows=(z0 - a, z1 - a))
        idx = np.argwhere(keep).astype(np.int32)
        values = dist[z0 - a:z1 - a][keep]
        idx[:, 0] += z0
        parts.append((idx, values))
        del dist, keep
        if progress is not None:
            progress(k + 1, total_steps)
    if count == 0:
        return float("nan")
    rmax = max((float(_radius_mm(r.max(), spacing_mm)) for _, r in parts if r.size), default=0.0)
    reach = int(np.ceil(rmax / sz)) + 1  # rows a sphere reaches past its centre
    total = 0.0
    for k, z0 in enumerate(starts):
        z1 = min(z0 + slab, nz)
        near = range(max(0, (z0 - reach) // slab), min(len(starts), (z1 + reach) // slab + 1))
        sub = np.concatenate([parts[n][0] for n in near])
        r_sub = np.concatenate([parts[n][1] for n in near])
        inside = (sub[:, 0] >= z0 - reach) & (sub[:, 0] < z1 + reach)
        sub, r_sub = sub[inside], r_sub[inside]
        sub[:, 0] -= z0
        out = np.zeros((z1 - z0, ny, nx), dtype=np.float32)
        _paint(out, sub, r_sub, spacing_mm)
        del sub, r_sub
        total += float(out.sum(dtype=np.float64))  # tau is 0 outside the structure
        if progress is not None:
            progress(len(starts) + k + 1, total_steps)
    return total / count

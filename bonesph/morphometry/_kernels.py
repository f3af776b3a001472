"""Compiled kernels behind :mod:`bonesph.morphometry.thickness` (imported lazily)."""

from __future__ import annotations

import numba as nb
import numpy as np

__all__ = ["ridge_flags", "paint_spheres"]


@nb.njit(parallel=True, cache=True)
def ridge_flags(dist, sz, sy, sx):
    """True where the sphere of radius dist[p] is not inside a 26-neighbour's sphere.

    Sphere p lies inside sphere q when dist[q] >= dist[p] + |p - q|.
    """
    nz, ny, nx = dist.shape
    keep = np.zeros(dist.shape, dtype=np.bool_)
    for k in nb.prange(nz):
        for j in range(ny):
            for i in range(nx):
                r = dist[k, j, i]
                if r <= 0:
                    continue
                covered = False
                for dk in range(-1, 2):
                    kk = k + dk
                    if kk < 0 or kk >= nz:
                        continue
                    for dj in range(-1, 2):
                        jj = j + dj
                        if jj < 0 or jj >= ny:
                            continue
                        for di in range(-1, 2):
                            ii = i + di
                            if ii < 0 or ii >= nx or (dk == 0 and dj == 0 and di == 0):
                                continue
                            step = np.sqrt((dk * sz) ** 2 + (dj * sy) ** 2 + (di * sx) ** 2)
                            if dist[kk, jj, ii] >= (r + step) * (1.0 + 1e-9):
                                covered = True
                                break
                        if covered:
                            break
                    if covered:
                        break
                keep[k, j, i] = not covered
    return keep


@nb.njit(parallel=True, cache=True)
def paint_spheres(out, idx, radius, sz, sy, sx):
    """out[x] = max(out[x], 2 r_p) for voxels x strictly inside sphere (p, r_p).

    ``idx`` is sorted by z; the volume is split into z-slabs and each slab is written by
    one thread only, so the maximum needs no atomics.
    """
    nz, ny, nx = out.shape
    m = idx.shape[0]
    rmax = 0.0
    for n in range(m):
        if radius[n] > rmax:
            rmax = radius[n]
    reach = int(np.ceil(rmax / sz)) + 1
    nslab = min(nz, 64)
    zc = idx[:, 0]
    for s in nb.prange(nslab):
        z0 = (s * nz) // nslab
        z1 = ((s + 1) * nz) // nslab
        lo = np.searchsorted(zc, z0 - reach)
        hi = np.searchsorted(zc, z1 + reach)
        for n in range(lo, hi):
            pk, pj, pi = idx[n, 0], idx[n, 1], idx[n, 2]
            r = radius[n]
            # strict inclusion; the relative 1e-9 keeps a boundary voxel at exactly d(p)
            # out under rounding
            r2 = r * r * (1.0 - 1e-9)
            tau = np.float32(2.0 * r)
            rk = int(r / sz)
            rj = int(r / sy)
            ri = int(r / sx)
            ka = max(pk - rk, z0)
            kb = min(pk + rk, z1 - 1)
            for k in range(ka, kb + 1):
                dz2 = ((k - pk) * sz) ** 2
                for j in range(max(pj - rj, 0), min(pj + rj, ny - 1) + 1):
                    dzy2 = dz2 + ((j - pj) * sy) ** 2
                    if dzy2 >= r2:
                        continue
                    for i in range(max(pi - ri, 0), min(pi + ri, nx - 1) + 1):
                        d2 = dzy2 + ((i - pi) * sx) ** 2
                        if d2 < r2 and out[k, j, i] < tau:
                            out[k, j, i] = tau
    return out

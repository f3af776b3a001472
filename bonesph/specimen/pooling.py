"""Voxels -> particles by the reference study's pooling rule.

The segmented volume is cut into non-overlapping n x n x n voxel groups; a group whose
bone fraction exceeds ``fill_fraction`` becomes one particle at the group centre, with
volume (n s)^3 (Kulper et al. 2017: n = 8, fraction 0.5, s = 17.33 um, spacing 0.1386 mm).
Voxels left over at the +x, +y, +z ends (when a dimension is not a multiple of n) are
dropped.

The volume is read n slices at a time, so pooling a memory-mapped 664 x 664 x 1264 scan
needs only one slab of n x 664 x 664 voxels in memory beside the (tiny) result.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np

from bonesph.errors import InputError

__all__ = ["PooledGrid", "pool_groups"]


@dataclass(frozen=True, eq=False)
class PooledGrid:
    """Bone fraction of every pooling group.

    Attributes:
        fraction: bone voxel fraction per group, float32 shape (gz, gy, gx).
        spacing_mm: particle spacing n * voxel size along (z, y, x) [mm].
        group: n, voxels per group edge.
    """

    fraction: np.ndarray
    spacing_mm: tuple[float, float, float]
    group: int

    def occupied(self, fill_fraction: float) -> np.ndarray:
        """Groups that become particles: fraction > fill_fraction, bool (gz, gy, gx)."""
        return self.fraction > fill_fraction


def pool_groups(data: np.ndarray, spacing_mm: tuple[float, float, float], n: int, *,
                to_mask: Callable[[np.ndarray], np.ndarray] | None = None,
                progress: Callable[[int, int], None] | None = None) -> PooledGrid:
    """Bone fraction of each n^3 voxel group, slab by slab.

    Args:
        data: the volume [z, y, x]; greyscale (then ``to_mask`` segments each slab) or
            bool. May be a memory map.
        spacing_mm: voxel size along (z, y, x) [mm].
        n: group edge length in voxels (>= 1).
        to_mask: slab -> bool bone mask; identity on bool data when None.
        progress: called as progress(done_slabs, total_slabs).

    Returns:
        The :class:`PooledGrid`.

    Raises:
        InputError: n < 1, or the volume smaller than one group along an axis.
    """
    if n < 1:
        raise InputError(f"--pool {n}: the pooling group must be at least 1 voxel",
                         "give --pool N with N >= 1 (the study used 8)")
    nz, ny, nx = data.shape
    gz, gy, gx = nz // n, ny // n, nx // n
    if min(gz, gy, gx) == 0:
        raise InputError(
            f"the volume ({nx} x {ny} x {nz} voxels, x y z) is smaller than one pooling group "
            f"of {n} x {n} x {n} voxels",
            "use a smaller --pool N or a larger volume",
        )
    if to_mask is None:
        to_mask = _as_bool
    frac = np.empty((gz, gy, gx), dtype=np.float32)
    inv = np.float32(1.0 / n**3)
    for k in range(gz):
        slab = to_mask(np.asarray(data[k * n:(k + 1) * n, : gy * n, : gx * n]))
        counts = slab.reshape(n, gy, n, gx, n).sum(axis=(0, 2, 4), dtype=np.int32)
        frac[k] = counts * inv
        if progress is not None:
            progress(k + 1, gz)
    sp = tuple(float(n * s) for s in spacing_mm)
    return PooledGrid(fraction=frac, spacing_mm=sp, group=n)  # type: ignore[arg-type]


def _as_bool(slab: np.ndarray) -> np.ndarray:
    return slab.astype(bool, copy=False)

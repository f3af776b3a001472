"""Neighbour search: a cell list rebuilt every step, giving a CSR list of all pairs within
the kernel support, with each pair's kernel value and gradient computed once.

Layout of a :class:`NeighbourList` (full list: every pair appears as i->j and j->i):

- ``start`` (n + 1,) int64: the neighbours of i are ``j[start[i]:start[i+1]]``;
- ``j`` (npairs,) int32;
- ``w`` (npairs,) W(r_ij) [1/mm^3];
- ``gw`` (npairs, 3) grad_i W_ij = dW/dr (x_i - x_j)/r_ij [1/mm^4].

The cell edge equals the support radius 2h, so the 27 cells around a particle's cell hold
all its neighbours. :func:`neighbours_reference` (scipy's k-d tree) is the independent
check.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["NeighbourList", "build_neighbours", "neighbours_reference"]


@dataclass(frozen=True, eq=False)
class NeighbourList:
    """All pairs within the support, CSR by particle (see module docstring)."""

    start: np.ndarray
    j: np.ndarray
    w: np.ndarray
    gw: np.ndarray

    @property
    def pair_count(self) -> int:
        """Directed pairs (each unordered pair counts twice)."""
        return int(self.j.shape[0])


def build_neighbours(x: np.ndarray, h: float, kernel: int = 0, *, max_per_particle: int = 200) -> NeighbourList:
    """Pairs within 2h of each particle, with W and grad W, by a cell list.

    Args:
        x: positions [mm], (n, 3).
        h: smoothing length [mm].
        kernel: kernels.CUBIC or kernels.WENDLAND_C2.
        max_per_particle: a particle with more neighbours is an error (the particles
            have collapsed onto one another), not a silent truncation.

    Raises:
        RuntimeError: neighbour overflow.
    """
    from bonesph.sph import _cpu

    radius = 2.0 * h
    x = np.ascontiguousarray(x)
    lo = x.min(axis=0) - 1e-9
    ncell = np.maximum(((x.max(axis=0) - lo) / radius).astype(np.int64) + 1, 1)
    if int(np.prod(ncell)) > 8 * x.shape[0] + 1000:
        # Sparse clouds: cap the grid; cells larger than the radius stay correct.
        scale = (np.prod(ncell) / (8 * x.shape[0] + 1000)) ** (1 / 3)
        ncell = np.maximum((ncell / scale).astype(np.int64), 1)
    cell_size = (x.max(axis=0) - lo) / ncell + 1e-12
    cell_size = np.maximum(cell_size, radius)
    order, cell_start = _cpu.cell_sort(x, lo, cell_size, ncell)
    counts = np.empty(x.shape[0], dtype=np.int64)
    _cpu.count_neighbours(x, lo, cell_size, ncell, order, cell_start, radius, counts)
    worst = int(counts.max()) if counts.size else 0
    if worst > max_per_particle:
        i = int(counts.argmax())
        raise RuntimeError(f"neighbour overflow: particle {i} at {x[i].tolist()} mm has {worst} neighbours "
                           f"(limit {max_per_particle}); particles have collapsed or h is too large")
    start = np.zeros(x.shape[0] + 1, dtype=np.int64)
    np.cumsum(counts, out=start[1:])
    npairs = int(start[-1])
    j = np.empty(npairs, dtype=np.int32)
    w = np.empty(npairs, dtype=x.dtype)
    gw = np.empty((npairs, 3), dtype=x.dtype)
    _cpu.fill_neighbours(x, lo, cell_size, ncell, order, cell_start, radius, h, kernel, start, j, w, gw)
    return NeighbourList(start=start, j=j, w=w, gw=gw)


def neighbours_reference(x: np.ndarray, h: float) -> list[set[int]]:
    """Neighbour sets within 2h (excluding self) by scipy's k-d tree: the oracle."""
    from scipy.spatial import cKDTree

    tree = cKDTree(x)
    pairs = tree.query_ball_point(x, r=2.0 * h * (1 - 1e-12))
    return [set(p) - {i} for i, p in enumerate(pairs)]

"""Neighbour search: a cell list rebuilt every step, giving a CSR list of all pairs within
the kernel support, with each pair's kernel value and gradient factor computed once.

Layout of a :class:`NeighbourList` (full list: every pair appears as i->j and j->i):

- ``rows`` (n, 2) int64: the neighbours of i are ``j[rows[i, 0]:rows[i, 1]]``. A list
  from the cell list is compact (rows[i, 1] == rows[i + 1, 0]); one from Verlet
  candidates keeps each row where its candidates are and leaves gaps, so it is filled in
  one pass without counting the pairs first (:class:`VerletLists`);
- ``j`` (slots,) int32;
- ``w`` (slots,) W(r_ij) [1/mm^3]; empty for Verlet lists made without kernel values
  (only the artificial stress and XSPH read W);
- ``fw`` (slots,) the gradient factor F_ij = (dW/dr)/r_ij [1/mm^5], so that
  grad_i W_ij = F_ij (x_i - x_j) at the positions the list was made for.

The pair loops form grad_i W_ij from F_ij and the positions they read anyway: storing
the factor instead of the vector cuts the pair data written every step from 36 to 12
bytes (without W) and that read by the gradient pass from 28 to 12; on one thread at
100,000 particles the gradient pass without correction went from 20.5 to 13 ms, and the
vector formed is the same product, so the same bits. :meth:`NeighbourList.gradients`
gives the vectors to code that wants them stored.

The cell edge equals the support radius 2h, so the 27 cells around a particle's cell hold
all its neighbours. :func:`neighbours_reference` (scipy's k-d tree) is the independent
check.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["NeighbourList", "build_neighbours", "neighbours_reference", "VerletLists", "compact_rows"]


def compact_rows(counts: np.ndarray) -> np.ndarray:
    """Rows (n, 2) of a compact list with ``counts[i]`` pairs in row i."""
    rows = np.zeros((counts.shape[0], 2), dtype=np.int64)
    np.cumsum(counts, out=rows[:, 1])
    rows[1:, 0] = rows[:-1, 1]
    return rows


@dataclass(frozen=True, eq=False)
class NeighbourList:
    """All pairs within the support, CSR by particle (see module docstring)."""

    rows: np.ndarray
    j: np.ndarray
    w: np.ndarray
    fw: np.ndarray
    #: an upper bound of max(j - i) over the pairs (-1: not known); a Verlet list's
    #: candidates give it (the force loop's chunks, bonesph.sph.backends.cpu_loops.forces)
    band: int = -1

    @property
    def counts(self) -> np.ndarray:
        """Pairs in each row, (n,)."""
        return self.rows[:, 1] - self.rows[:, 0]

    @property
    def pair_count(self) -> int:
        """Directed pairs (each unordered pair counts twice)."""
        return int(self.counts.sum())

    def row(self, i: int) -> np.ndarray:
        """The neighbours of particle i."""
        return self.j[self.rows[i, 0]:self.rows[i, 1]]

    def slots(self) -> np.ndarray:
        """The slots of ``j`` (and ``w``, ``fw``) the rows hold, row by row, (pair_count,):
        0 .. pair_count - 1 for a compact list; a Verlet list's gaps left out."""
        counts = self.counts
        first = np.cumsum(counts) - counts  # where each row would start if compact
        return np.arange(int(counts.sum())) + np.repeat(self.rows[:, 0] - first, counts)

    def gradients(self, x: np.ndarray) -> np.ndarray:
        """grad_i W_ij = F_ij (x_i - x_j) of every pair, row by row, (pair_count, 3)
        [1/mm^4], with ``x`` the positions the list was made for (the pair loops form
        the same products)."""
        owner = np.repeat(np.arange(self.rows.shape[0]), self.counts)
        s = self.slots()
        return self.fw[s, None] * (x[owner] - x[self.j[s]])


def build_neighbours(x: np.ndarray, h: float, kernel: int = 0, *, max_per_particle: int = 200,
                     radius: float | None = None, values: bool = True, hs: np.ndarray | None = None,
                     pad: float = 0.0) -> NeighbourList:
    """Pairs within 2h of each particle, with W and the gradient factor, by a cell list.

    Args:
        x: positions [mm], (n, 3).
        h: smoothing length [mm].
        kernel: kernels.CUBIC or kernels.WENDLAND_C2.
        max_per_particle: a particle with more neighbours is an error (the particles
            have collapsed onto one another), not a silent truncation.
        values: compute W and F; without them ``w`` and ``fw`` are empty (Verlet
            candidates need only the indices).
        hs: each particle's smoothing length (n,) [mm] for a multi-resolution model:
            the pairs are then those with r_ij < h_i + h_j + pad (the pair's support
            2 h_ij, h_ij = (h_i + h_j) / 2), with W and F at h_ij; ``h`` and ``radius``
            are not read. None: one smoothing length.
        pad: added to each pair's support when ``hs`` is given (a Verlet skin) [mm].

    Raises:
        RuntimeError: neighbour overflow.
        SolverError: a non-finite position (a run gone unstable: NaN would size the cell
            grid from garbage and fail as an allocation of terabytes).
    """
    from bonesph.sph.backends import cpu_loops as _cpu

    if hs is not None:
        return _build_neighbours_var(x, np.ascontiguousarray(hs, dtype=np.float64), float(pad), kernel,
                                     max_per_particle, values)
    radius = 2.0 * h if radius is None else radius
    x = np.ascontiguousarray(x)
    lo, cell_size, ncell = _grid(x, radius)
    order, cell_start = _cpu.cell_sort(x, lo, cell_size, ncell)
    counts = np.empty(x.shape[0], dtype=np.int64)
    _cpu.count_neighbours(x, lo, cell_size, ncell, order, cell_start, radius, counts)
    rows, j, w, fw = _allocate(x, counts, max_per_particle, values)
    _cpu.fill_neighbours(x, lo, cell_size, ncell, order, cell_start, radius, h, kernel, bool(values), rows, j, w, fw)
    return NeighbourList(rows=rows, j=j, w=w, fw=fw)


def _check_finite(x: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> None:
    """A non-finite position (lo, hi: x's min and max, which carry NaN and inf) is a run
    gone unstable: NaN would size the cell grid from garbage and fail as an allocation of
    terabytes."""
    if not (np.isfinite(lo).all() and np.isfinite(hi).all()):
        from bonesph.errors import SolverError

        bad = np.flatnonzero(~np.isfinite(x).all(axis=1))
        raise SolverError(f"particle {bad[0]} has a non-finite position ({x[bad[0]].tolist()} mm; "
                          f"{bad.size} particle(s) in all): the run became unstable before the neighbour "
                          "search; lower the CFL number, or the correction's order")


def _grid(x: np.ndarray, edge: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(lo, cell_size, ncell) of a cell grid over x with cells of at least ``edge``
    (SolverError for a non-finite position)."""
    lo = x.min(axis=0) - 1e-9
    hi = x.max(axis=0)
    _check_finite(x, lo, hi)
    ncell = np.maximum(((hi - lo) / edge).astype(np.int64) + 1, 1)
    if int(np.prod(ncell)) > 8 * x.shape[0] + 1000:
        # Sparse clouds: cap the grid; cells larger than the radius stay correct.
        scale = (np.prod(ncell) / (8 * x.shape[0] + 1000)) ** (1 / 3)
        ncell = np.maximum((ncell / scale).astype(np.int64), 1)
    cell_size = np.maximum((hi - lo) / ncell + 1e-12, edge)
    return lo, cell_size, ncell


def _allocate(x: np.ndarray, counts: np.ndarray, max_per_particle: int, values: bool):
    """(rows, j, w, fw) of a compact list with counts[i] pairs in row i; a row over
    max_per_particle is an error (the particles have collapsed onto one another), not a
    silent truncation."""
    worst = int(counts.max()) if counts.size else 0
    if worst > max_per_particle:
        i = int(counts.argmax())
        raise RuntimeError(f"neighbour overflow: particle {i} at {x[i].tolist()} mm has {worst} neighbours "
                           f"(limit {max_per_particle}); particles have collapsed or h is too large")
    rows = compact_rows(counts)
    npairs = int(rows[-1, 1]) if rows.shape[0] else 0
    return (rows, np.empty(npairs, dtype=np.int32), np.empty(npairs if values else 0, dtype=x.dtype),
            np.empty(npairs if values else 0, dtype=x.dtype))


def _build_neighbours_var(x: np.ndarray, hs: np.ndarray, pad: float, kernel: int, max_per_particle: int,
                          values: bool) -> NeighbourList:
    """build_neighbours for particles of different smoothing lengths: a cell list whose
    edge is the smallest pair's reach 2 h_min + pad, each particle scanning the cells
    within its own reach h_i + h_max + pad (scan_neighbours_var skips the cells beyond
    h_i + the cell's largest h + pad)."""
    from bonesph.sph.backends import cpu_loops as _cpu

    x = np.ascontiguousarray(x)
    if hs.shape != (x.shape[0],) or not np.all(hs > 0):
        raise ValueError("hs must hold one positive smoothing length per particle")
    lo, cell_size, ncell = _grid(x, 2.0 * float(hs.min()) + pad)
    reach = int(np.ceil((float(hs.max()) * 2.0 + pad) / float(cell_size.min())))
    order, cell_start = _cpu.cell_sort(x, lo, cell_size, ncell)
    hmax = _cpu.cell_max_h(order, cell_start, hs)
    counts = np.empty(x.shape[0], dtype=np.int64)
    _cpu.count_neighbours_var(x, lo, cell_size, ncell, order, cell_start, hs, pad, reach, hmax, counts)
    rows, j, w, fw = _allocate(x, counts, max_per_particle, values)
    _cpu.fill_neighbours_var(x, lo, cell_size, ncell, order, cell_start, hs, pad, reach, hmax, kernel, bool(values),
                             rows, j, w, fw)
    return NeighbourList(rows=rows, j=j, w=w, fw=fw)


def neighbours_reference(x: np.ndarray, h: float) -> list[set[int]]:
    """Neighbour sets within 2h (excluding self) by scipy's k-d tree: the oracle."""
    from scipy.spatial import cKDTree

    tree = cKDTree(x)
    pairs = tree.query_ball_point(x, r=2.0 * h * (1 - 1e-12))
    return [set(p) - {i} for i, p in enumerate(pairs)]


class VerletLists:
    """Pairs within the support found every step from a candidate list with a skin.

    Candidates are all pairs within 2h (1 + skin) found by the cell list; they are rebuilt
    when any particle has moved more than half the skin since, so no pair within 2h can be
    missing (two particles approach by at most twice the largest displacement). Every
    step the candidates are filtered to r < 2h and W, F computed: the same pairs as
    :func:`build_neighbours`, at a fraction of the search cost (about 1.5 candidates per
    pair instead of the 27 cells' ~90 particles).

    Args:
        h: smoothing length [mm].
        kernel: kernels.CUBIC or kernels.WENDLAND_C2.
        skin: skin as a fraction of the support 2h.
        kernel_values: fill W_ij as well (the artificial stress and XSPH need it). Without
            it the lists' ``w`` is empty: 8 bytes a pair less to write every step.
        hs: each particle's smoothing length (n,) for a multi-resolution model (pairs
            within h_i + h_j, kernels at h_ij; ``h`` is then the smallest, which sets the
            skin); None: one smoothing length.
    """

    def __init__(self, h: float, kernel: int = 0, skin: float = 0.15, kernel_values: bool = True,
                 hs: np.ndarray | None = None) -> None:
        self.h = h
        self.h_particle = hs  # as given (the stepper's workspace compares it with its model's)
        self.hs = None if hs is None else np.ascontiguousarray(hs, dtype=np.float64)
        self._hs_as = {}  # hs (or an empty array for one h) in the positions' dtype, for the fill
        self.kernel = kernel
        self.kernel_values = bool(kernel_values)
        self.skin_mm = skin * 2.0 * h
        self.x_ref = None
        self.candidates = None
        self.rebuilds = 0
        self._buf = None  # rows and pair buffers reused step to step (no fresh pages every step)
        self.band = -1  # forward_band of the candidates: bounds that of every list made from them

    def update(self, x: np.ndarray) -> NeighbourList:
        """The pairs of the current positions ``x`` (valid until the next update: the
        arrays are reused)."""
        from bonesph.sph.backends import cpu_loops as _cpu

        if self.x_ref is None or self.x_ref.shape != x.shape or \
                _cpu.max_sq_displacement(x, self.x_ref) > (0.5 * self.skin_mm) ** 2:
            self.candidates = build_neighbours(x, self.h, self.kernel, radius=2.0 * self.h + self.skin_mm,
                                               max_per_particle=400, values=False,
                                               hs=self.hs, pad=self.skin_mm)
            _cpu.sort_rows(self.candidates.rows, self.candidates.j)
            self.x_ref = x.astype(np.float64)
            self.band = int(_cpu.forward_band(self.candidates.rows, self.candidates.j))
            self.rebuilds += 1
        c = self.candidates
        n = x.shape[0]
        ncand = c.j.shape[0]
        # the pairs go in their candidates' slots: arrays as long as the candidates'
        if self._buf is None or self._buf[1].shape[0] < ncand or self._buf[3].dtype != x.dtype \
                or self._buf[0].shape[0] != n:
            cap = int(ncand * 1.2) + 16
            self._buf = (np.empty((n, 2), dtype=np.int64), np.empty(cap, dtype=np.int32),
                         np.empty(cap if self.kernel_values else 0, dtype=x.dtype), np.empty(cap, dtype=x.dtype))
        rows, j, w, fw = self._buf
        hs = self._hs_as.get(x.dtype)
        if hs is None:  # one h: an empty array selects the fill's uniform path
            hs = self._hs_as[x.dtype] = np.empty(0, x.dtype) if self.hs is None else self.hs.astype(x.dtype)
        _cpu.fill_from_candidates(x, c.rows, c.j, 2.0 * self.h, self.h, hs, self.kernel, self.kernel_values, rows, j,
                                  w, fw)
        return NeighbourList(rows=rows, j=j[:ncand], w=w[:ncand], fw=fw[:ncand], band=self.band)

"""Trabecular morphometry of a segmented volume: BV/TV, Tb.Th, Tb.Sp, Tb.N, and on request
the architecture: fabric (DA), connectivity density and SMI.

Definitions (all lengths in mm, spacing-aware):

- BV/TV: bone voxels / all voxels of the volume of interest.
- Tb.Th: mean local thickness of the bone (maximal inscribed spheres, Hildebrand &
  Ruegsegger 1997, J Microsc 185:67), reported as a sphere diameter; the mean is taken
  over bone voxels (volume-weighted), as BoneJ and CTAn do.
- Tb.Sp: the same on the marrow space (the complement of the bone).
- Tb.N = (BV/TV) / Tb.Th, the parallel-plate definition used by Bruker CTAn, whose
  numbers the reference study reports (Kulper et al. 2017, Table 3: e.g. specimen 1,
  0.1788 / 0.22 mm = 0.81 per mm against the tabulated 0.82).
- DA, fabric eigenvalues and eigenvectors: the mean-intercept-length fabric tensor,
  :mod:`bonesph.morphometry.fabric` (Harrigan & Mann 1984; DA as BoneJ).
- Conn.D: (1 - delta_chi) / volume from the edge-corrected Euler characteristic,
  :mod:`bonesph.morphometry.connectivity` (Odgaard & Gundersen 1993).
- SMI: structure model index 6 V (dS/dr) / S^2 on a smoothed iso-surface,
  :mod:`bonesph.morphometry.smi` (Hildebrand & Ruegsegger 1997).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from bonesph.errors import InputError

__all__ = ["Morphometry", "measure", "measure_architecture"]


@dataclass(frozen=True)
class Morphometry:
    """Morphometric indices of one volume of interest.

    Attributes:
        bv_tv: bone volume fraction [-].
        tb_th_mm: mean trabecular thickness [mm].
        tb_sp_mm: mean trabecular separation [mm].
        tb_n_per_mm: trabecular number (BV/TV)/Tb.Th [1/mm].
        voxel_count: voxels in the volume of interest.
        spacing_mm: voxel size along (z, y, x) [mm].
        da: degree of anisotropy 1 - lambda_min / lambda_max of the MIL fabric tensor [-].
        fabric_eigenvalues: eigenvalues of the fabric tensor normalised to sum 1,
            ascending (the first belongs to the longest mean intercept length) [-].
        fabric_eigenvectors: unit eigenvectors, one per row in the order of the
            eigenvalues, components (x, y, z).
        conn_d_per_mm3: connectivity density Conn.D [1/mm^3].
        smi: structure model index [-] (0 plates, 3 rods, 4 spheres).

    The last five are None unless :func:`measure` was asked for the architecture.
    """

    bv_tv: float
    tb_th_mm: float
    tb_sp_mm: float
    tb_n_per_mm: float
    voxel_count: int
    spacing_mm: tuple[float, float, float]
    da: float | None = None
    fabric_eigenvalues: tuple[float, float, float] | None = None
    fabric_eigenvectors: tuple[tuple[float, float, float], ...] | None = None
    conn_d_per_mm3: float | None = None
    smi: float | None = None

    def as_dict(self) -> dict:
        """Plain JSON-ready dictionary with the documented keys (architecture keys only when measured)."""
        d = asdict(self)
        d["spacing_mm"] = list(self.spacing_mm)
        for key in _ARCHITECTURE_KEYS:
            if d[key] is None:
                del d[key]
        if self.fabric_eigenvalues is not None:
            d["fabric_eigenvalues"] = list(self.fabric_eigenvalues)
            d["fabric_eigenvectors"] = [list(r) for r in self.fabric_eigenvectors]
        return d


_ARCHITECTURE_KEYS = ("da", "fabric_eigenvalues", "fabric_eigenvectors", "conn_d_per_mm3", "smi")


def measure_architecture(mask: np.ndarray, spacing_mm: tuple[float, float, float], *, seed: int = 0,
                         progress=None) -> dict:
    """DA, fabric eigen-decomposition, Conn.D and SMI of a binary bone volume.

    Args:
        mask: True = bone, shape (nz, ny, nx), at least 2 voxels on each axis.
        spacing_mm: voxel size along (z, y, x) [mm].
        seed: seed of the fabric's test lines (the same seed, the same numbers).
        progress: called as progress(done, 3) after the fabric, Conn.D and SMI.

    Returns:
        The five architecture fields of :class:`Morphometry`, by name.
    """
    from bonesph.morphometry.connectivity import measure_connectivity
    from bonesph.morphometry.fabric import measure_fabric
    from bonesph.morphometry.smi import structure_model_index

    say = progress or (lambda _d, _t: None)
    fab = measure_fabric(mask, spacing_mm, seed=seed)
    say(1, 3)
    conn_d = measure_connectivity(mask, spacing_mm).conn_d_per_mm3
    say(2, 3)
    smi = structure_model_index(mask, spacing_mm).smi
    say(3, 3)
    return {
        "da": fab.da,
        "fabric_eigenvalues": tuple(float(v) for v in fab.eigenvalues),
        "fabric_eigenvectors": tuple(tuple(float(c) for c in row) for row in fab.eigenvectors),
        "conn_d_per_mm3": conn_d,
        "smi": smi,
    }


#: above this many voxels Tb.Th and Tb.Sp are computed slab by slab (the same numbers,
#: a bounded memory: thickness.mean_local_thickness), in slabs of about SLAB_SIZE voxels
#: (about 7 bytes a voxel of a slab and its margins while its distances are taken)
SLAB_VOXELS = 50_000_000
SLAB_SIZE = 100_000_000


def measure(mask: np.ndarray, spacing_mm: tuple[float, float, float], *, source: str = "",
            architecture: bool = False, progress=None) -> Morphometry:
    """Measure BV/TV, Tb.Th, Tb.Sp and Tb.N of a binary bone volume, and on request DA, the
    fabric, Conn.D and SMI.

    Args:
        mask: True = bone, shape (nz, ny, nx).
        spacing_mm: voxel size along (z, y, x) [mm].
        source: name used in error messages.
        architecture: also measure the fabric, Conn.D and SMI (:func:`measure_architecture`).
        progress: called as progress(done, total) through the two thickness measurements
            (slab by slab above SLAB_VOXELS) and the three of the architecture (each
            counted as one thickness pass).

    Returns:
        The :class:`Morphometry` of the whole array.

    Raises:
        InputError: when the segmentation is empty or all bone.
    """
    from bonesph.morphometry.thickness import local_thickness

    mask = np.asarray(mask, dtype=bool)
    n = mask.size
    n_bone = int(np.count_nonzero(mask))
    where = f"{source}: " if source else ""
    if n_bone == 0:
        raise InputError(f"{where}the segmentation contains no bone voxels",
                         "check the greyscale window (--window LO HI) or use --otsu")
    if n_bone == n:
        raise InputError(f"{where}the segmentation is all bone: no marrow space to measure",
                         "raise the lower end of the greyscale window or use --otsu")
    ny, nx = mask.shape[1:]
    slabs = 1 if n <= SLAB_VOXELS else -(-mask.shape[0] // max(16, SLAB_SIZE // max(ny * nx, 1)))
    total = 2 * slabs + (2 * slabs if architecture else 0)  # the architecture weighs about a thickness pass

    def stage(first: int, weight: float):
        if progress is None:
            return None
        return lambda d, t: progress(min(total, first + int(round(weight * d / t))), total)

    if n > SLAB_VOXELS:
        from bonesph.morphometry.thickness import mean_local_thickness

        slab = max(16, SLAB_SIZE // max(ny * nx, 1))
        tb_th = mean_local_thickness(mask, spacing_mm, slab=slab, progress=stage(0, slabs))
        tb_sp = mean_local_thickness(mask, spacing_mm, invert=True, slab=slab, progress=stage(slabs, slabs))
    else:
        th = local_thickness(mask, spacing_mm)
        tb_th = float(th[mask].mean(dtype=np.float64))
        del th
        if progress is not None:
            progress(1, total)
        sp = local_thickness(~mask, spacing_mm)
        tb_sp = float(sp[~mask].mean(dtype=np.float64))
        del sp
        if progress is not None:
            progress(2, total)
    bv_tv = n_bone / n
    extra = measure_architecture(mask, spacing_mm, progress=stage(2 * slabs, 2 * slabs)) if architecture else {}
    return Morphometry(bv_tv=bv_tv, tb_th_mm=tb_th, tb_sp_mm=tb_sp, tb_n_per_mm=bv_tv / tb_th,
                       voxel_count=n, spacing_mm=tuple(float(s) for s in spacing_mm), **extra)

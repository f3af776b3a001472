"""Trabecular morphometry of a segmented volume: BV/TV, Tb.Th, Tb.Sp, Tb.N.

Definitions (all lengths in mm, spacing-aware):

- BV/TV: bone voxels / all voxels of the volume of interest.
- Tb.Th: mean local thickness of the bone (maximal inscribed spheres, Hildebrand &
  Ruegsegger 1997, J Microsc 185:67), reported as a sphere diameter; the mean is taken
  over bone voxels (volume-weighted), as BoneJ and CTAn do.
- Tb.Sp: the same on the marrow space (the complement of the bone).
- Tb.N = (BV/TV) / Tb.Th, the parallel-plate definition used by Bruker CTAn, whose
  numbers the reference study reports (Kulper et al. 2017, Table 3: e.g. specimen 1,
  0.1788 / 0.22 mm = 0.81 per mm against the tabulated 0.82).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from bonesph.errors import InputError

__all__ = ["Morphometry", "measure"]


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
    """

    bv_tv: float
    tb_th_mm: float
    tb_sp_mm: float
    tb_n_per_mm: float
    voxel_count: int
    spacing_mm: tuple[float, float, float]

    def as_dict(self) -> dict:
        """Plain JSON-ready dictionary with the documented keys."""
        d = asdict(self)
        d["spacing_mm"] = list(self.spacing_mm)
        return d


def measure(mask: np.ndarray, spacing_mm: tuple[float, float, float], *, source: str = "") -> Morphometry:
    """Measure BV/TV, Tb.Th, Tb.Sp and Tb.N of a binary bone volume.

    Args:
        mask: True = bone, shape (nz, ny, nx).
        spacing_mm: voxel size along (z, y, x) [mm].
        source: name used in error messages.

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
    th = local_thickness(mask, spacing_mm)
    tb_th = float(th[mask].mean(dtype=np.float64))
    del th
    sp = local_thickness(~mask, spacing_mm)
    tb_sp = float(sp[~mask].mean(dtype=np.float64))
    bv_tv = n_bone / n
    return Morphometry(bv_tv=bv_tv, tb_th_mm=tb_th, tb_sp_mm=tb_sp, tb_n_per_mm=bv_tv / tb_th,
                       voxel_count=n, spacing_mm=tuple(float(s) for s in spacing_mm))

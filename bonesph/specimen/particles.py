"""Pooled voxel groups -> a :class:`~bonesph.specimen.model.Specimen`, with the resin jacket.

The reference study wrapped each block in 2.5 mm of epoxy putty on its four sides and
modelled about 1 mm of it (Kulper et al. 2017). Here the jacket is a layer of particles
of the second material on the same lattice as the bone, filling every lattice site within
``resin_mm`` of the block's four side faces (x and y), over the block's full height, and
optionally a layer under the bottom face (z > Lz) spanning the jacket too.
"""

from __future__ import annotations

import numpy as np

from bonesph.errors import InputError
from bonesph.specimen.model import BONE, RESIN, Specimen
from bonesph.specimen.pooling import PooledGrid

__all__ = ["specimen_from_grid", "resin_layers"]


def resin_layers(resin_mm: float, spacing_mm: float) -> int:
    """Number of lattice layers that make a jacket of ``resin_mm`` [mm].

    Raises:
        InputError: a negative thickness, or a positive one below half a spacing.
    """
    if resin_mm < 0:
        raise InputError(f"--resin-mm {resin_mm:g}: the resin thickness is negative",
                         "give a thickness >= 0 mm (0 = no jacket; the study modelled about 1 mm)")
    m = int(round(resin_mm / spacing_mm))
    if resin_mm > 0 and m == 0:
        raise InputError(
            f"--resin-mm {resin_mm:g} is thinner than half a particle spacing ({spacing_mm:.4g} mm)",
            f"give at least {spacing_mm / 2:.4g} mm, or 0 for no jacket",
        )
    return m


def specimen_from_grid(grid: PooledGrid, *, fill_fraction: float = 0.5, resin_mm: float = 0.0,
                       resin_bottom: bool = False, provenance: dict | None = None) -> Specimen:
    """Particles at the centres of occupied groups, plus the resin jacket.

    Args:
        grid: bone fraction of each pooling group.
        fill_fraction: a group becomes a bone particle when its bone fraction exceeds
            this (the study: 0.5).
        resin_mm: jacket thickness on the four sides [mm]; 0 for none.
        resin_bottom: also put a jacket layer under the bottom face (z = Lz).
        provenance: recorded in the specimen.

    Returns:
        The specimen; bone particles first (raster order k, j, i), then resin.

    Raises:
        InputError: a fill fraction outside [0, 1), no bone particle at all.
    """
    if not 0.0 <= fill_fraction < 1.0:
        raise InputError(f"--fill-fraction {fill_fraction:g} is outside [0, 1)",
                         "give a fraction such as 0.5 (the study's value)")
    hz, hy, hx = grid.spacing_mm
    gz, gy, gx = grid.fraction.shape
    occ = grid.occupied(fill_fraction)
    kji = np.argwhere(occ).astype(np.int32)
    if kji.shape[0] == 0:
        raise InputError(
            f"no pooling group has more than {fill_fraction:g} bone: the particle model would be empty",
            "lower --fill-fraction, use a smaller --pool N, or check the segmentation window",
        )
    bone_ijk = kji[:, ::-1].copy()
    bone_frac = grid.fraction[occ].astype(np.float32)

    m = resin_layers(resin_mm, min(hx, hy))
    resin_ijk = _jacket_sites(gx, gy, gz, m, m if resin_bottom else 0)

    ijk = np.concatenate([bone_ijk, resin_ijk]).astype(np.int32)
    h = np.array([hx, hy, hz])
    positions = (ijk + 0.5) * h
    n_b, n_r = bone_ijk.shape[0], resin_ijk.shape[0]
    mat = np.concatenate([np.full(n_b, BONE, np.uint8), np.full(n_r, RESIN, np.uint8)])
    frac = np.concatenate([bone_frac, np.ones(n_r, np.float32)])
    volumes = np.full(n_b + n_r, hx * hy * hz)
    prov = dict(provenance or {})
    prov.update(fill_fraction=fill_fraction, resin_mm=resin_mm, resin_layers=m, resin_bottom=resin_bottom,
                pool_group=grid.group)
    return Specimen(positions=positions, volumes=volumes, material_ids=mat, bone_fraction=frac,
                    lattice_index=ijk, spacing_mm=(hx, hy, hz),
                    bone_box_mm=((0.0, 0.0, 0.0), (gx * hx, gy * hy, gz * hz)), provenance=prov)


def _jacket_sites(gx: int, gy: int, gz: int, m_side: int, m_bottom: int) -> np.ndarray:
    """Lattice sites (i, j, k) of the jacket: outside the block, within m layers of it."""
    if m_side == 0 and m_bottom == 0:
        return np.empty((0, 3), dtype=np.int32)
    i = np.arange(-m_side, gx + m_side)
    j = np.arange(-m_side, gy + m_side)
    k = np.arange(0, gz + m_bottom)
    I, J, K = np.meshgrid(i, j, k, indexing="ij")
    inside = (I >= 0) & (I < gx) & (J >= 0) & (J < gy) & (K < gz)
    sites = np.stack([I[~inside], J[~inside], K[~inside]], axis=1)
    order = np.lexsort((sites[:, 0], sites[:, 1], sites[:, 2]))
    return sites[order].astype(np.int32)

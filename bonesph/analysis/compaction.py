"""MicroCT-like density volumes from the particle state, and the study's compaction maps.

Density volume: the bone particles' masses deposited onto a voxel grid over the bone
block by cloud-in-cell (trilinear) weights, divided by the voxel volume, as apparent
density [g/cm^3]; the relative density (apparent / tissue density) is the local bone
volume fraction, 1 inside intact bone.

Compaction map (Kulper et al. 2017): the density change from the intact state on the
coronal plane through the indenter axis (y = y_c), indenter voxels removed, Gaussian
smoothed. Smoothing that ignores the removed voxels is a normalised convolution,
G*(f m) / G*m with m the mask of voxels outside the indenter, so the empty indenter does
not bleed into the map as a false density loss.

Compaction figure of merit: the mean relative-density gain in the cylinder ahead of the
tip (r < a, z_tip < z < z_tip + a) against the gain in the sleeve around the indenter's
side (R(z) < r < R(z) + a, 0 < z < z_tip), with a the indenter radius, z_tip the tip
depth and R(z) the indenter's radius at depth z (a for a flat rod; for a cone of
half-angle t, min(a, (z_tip - z) tan t), so the sleeve follows the flanks).
The bolus index (ahead - side) / (|ahead| + |side|) is +1 for compaction only ahead of
the tip (a flat tip's bolus) and -1 for compaction only at the sides (a cone).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["DensityGrid", "deposit", "smooth_masked", "compaction_delta", "figure_of_merit", "coronal_index"]

#: t/mm^3 -> g/cm^3
G_PER_CM3 = 1e9


@dataclass(frozen=True)
class DensityGrid:
    """A voxel grid over a box: voxel (k, j, i) [z, y, x] has its centre at
    origin + (i + 1/2, j + 1/2, k + 1/2) voxel_mm.

    Attributes:
        origin_mm: (x, y, z) of the grid's corner [mm].
        voxel_mm: voxel edge [mm].
        shape_zyx: voxels along z, y, x.
    """

    origin_mm: tuple[float, float, float]
    voxel_mm: float
    shape_zyx: tuple[int, int, int]

    @classmethod
    def over_box(cls, lo, hi, voxel_mm: float) -> "DensityGrid":
        """The grid of voxels of ``voxel_mm`` covering the box lo..hi [mm]."""
        lo = np.asarray(lo, float)
        hi = np.asarray(hi, float)
        n = np.maximum(1, np.round((hi - lo) / voxel_mm).astype(int))
        return cls(tuple(float(v) for v in lo), float(voxel_mm), (int(n[2]), int(n[1]), int(n[0])))

    def centres(self, axis: int) -> np.ndarray:
        """Voxel-centre coordinates along axis 0 = x, 1 = y, 2 = z [mm]."""
        n = self.shape_zyx[2 - axis]
        return self.origin_mm[axis] + (np.arange(n) + 0.5) * self.voxel_mm

    def points(self) -> np.ndarray:
        """All voxel centres, (nz ny nx, 3) x, y, z [mm], in [z, y, x] raster order."""
        z, y, x = np.meshgrid(self.centres(2), self.centres(1), self.centres(0), indexing="ij")
        return np.stack([x.ravel(), y.ravel(), z.ravel()], axis=1)


def deposit(positions: np.ndarray, masses: np.ndarray, grid: DensityGrid) -> np.ndarray:
    """Apparent density [t/mm^3] on ``grid`` by cloud-in-cell deposition.

    Mass is conserved for particles whose eight neighbouring voxel centres lie inside
    the grid; weight falling outside is dropped (particles beyond the box).

    Returns:
        float64 array [z, y, x].
    """
    nz, ny, nx = grid.shape_zyx
    rho = np.zeros(nz * ny * nx)
    u = (np.asarray(positions, float) - np.asarray(grid.origin_mm)) / grid.voxel_mm - 0.5  # voxel-centre units
    base = np.floor(u).astype(np.int64)
    frac = u - base
    m = np.asarray(masses, float)
    dims = np.array([nx, ny, nz])
    for cx in (0, 1):
        for cy in (0, 1):
            for cz in (0, 1):
                corner = base + np.array([cx, cy, cz])
                w = (np.where(cx, frac[:, 0], 1 - frac[:, 0]) * np.where(cy, frac[:, 1], 1 - frac[:, 1])
                     * np.where(cz, frac[:, 2], 1 - frac[:, 2]))
                ok = ((corner >= 0) & (corner < dims)).all(axis=1)
                flat = (corner[ok, 2] * ny + corner[ok, 1]) * nx + corner[ok, 0]
                rho += np.bincount(flat, weights=w[ok] * m[ok], minlength=rho.size)
    return (rho / grid.voxel_mm**3).reshape(nz, ny, nx)


def smooth_masked(field: np.ndarray, keep: np.ndarray, sigma_vox: float) -> np.ndarray:
    """Gaussian smoothing over the voxels in ``keep`` only (normalised convolution);
    voxels outside ``keep`` become NaN."""
    from scipy.ndimage import gaussian_filter

    m = keep.astype(np.float64)
    num = gaussian_filter(np.where(keep, field, 0.0), sigma_vox, mode="nearest")
    den = gaussian_filter(m, sigma_vox, mode="nearest")
    with np.errstate(invalid="ignore", divide="ignore"):
        out = num / den
    out[~keep] = np.nan
    return out


def outside_indenter(grid: DensityGrid, indenter, offset_mm: float, *, shift_mm=None,
                     angle_rad: float = 0.0) -> np.ndarray:
    """Mask [z, y, x] of the voxels outside the indenter (SDF phi >= 0), the indenter
    displaced by ``offset_mm`` along its axis and ``shift_mm`` (3,) across it, and turned
    by ``angle_rad`` about its axis (a screw's thread)."""
    p = grid.points()
    if shift_mm is not None and np.any(shift_mm):
        p = p - np.asarray(shift_mm, dtype=np.float64)
    if angle_rad:
        a = np.asarray(indenter.axis, dtype=np.float64)
        c0 = np.asarray(indenter.axis_point_mm, dtype=np.float64) + float(offset_mm) * a
        q = p - c0
        c, s = np.cos(-angle_rad), np.sin(-angle_rad)  # turned back into the body's frame
        p = c0 + q * c + np.cross(a, q) * s + np.outer(q @ a, a) * (1.0 - c)
    phi = indenter.phi(p, offset_mm)
    return (np.asarray(phi) >= 0).reshape(grid.shape_zyx)


def compaction_delta(rho_now: np.ndarray, rho_intact: np.ndarray, keep: np.ndarray, *, tissue_density: float,
                     sigma_mm: float, voxel_mm: float) -> np.ndarray:
    """Smoothed change of relative density (now - intact) / tissue density [-], NaN in
    the indenter."""
    sig = sigma_mm / voxel_mm
    return smooth_masked((rho_now - rho_intact) / tissue_density, keep, sig)


def coronal_index(grid: DensityGrid, y_mm: float) -> int:
    """Index j of the voxel layer containing y = y_mm (the coronal plane)."""
    j = int(np.floor((y_mm - grid.origin_mm[1]) / grid.voxel_mm))
    return int(np.clip(j, 0, grid.shape_zyx[1] - 1))


def figure_of_merit(delta: np.ndarray, grid: DensityGrid, *, centre_xy, radius_mm: float, tip_z_mm: float,
                    half_angle_deg: float | None = None) -> dict:
    """Density gain ahead of the tip versus around the side (module docstring).

    Args:
        delta: relative-density change [z, y, x] (NaN in the indenter).
        centre_xy: indenter axis (x, y) [mm].
        radius_mm: indenter radius a [mm].
        tip_z_mm: depth of the tip below the open face z = 0 [mm].
        half_angle_deg: the cone's half-angle, None for a flat rod.

    Returns:
        {"ahead_gain", "side_gain" (mean relative-density change, [-]),
         "ratio_ahead_to_side" (None when the side gain is not positive),
         "bolus_index" (in [-1, 1]), "ahead_voxels", "side_voxels"}.
    """
    z, y, x = np.meshgrid(grid.centres(2), grid.centres(1), grid.centres(0), indexing="ij")
    r = np.hypot(x - centre_xy[0], y - centre_xy[1])
    a = radius_mm
    ahead = (r < a) & (z > tip_z_mm) & (z < tip_z_mm + a) & np.isfinite(delta)
    if half_angle_deg is None:
        R = np.full_like(z, a)
    else:
        R = np.minimum(a, np.maximum(tip_z_mm - z, 0.0) * np.tan(np.radians(half_angle_deg)))
    side = (r > R) & (r < R + a) & (z > 0) & (z < tip_z_mm) & np.isfinite(delta)
    g_ahead = float(delta[ahead].mean()) if ahead.any() else 0.0
    g_side = float(delta[side].mean()) if side.any() else 0.0
    denom = abs(g_ahead) + abs(g_side)
    return {"ahead_gain": g_ahead, "side_gain": g_side,
            "ratio_ahead_to_side": g_ahead / g_side if g_side > 0 else None,
            "bolus_index": (g_ahead - g_side) / denom if denom > 0 else 0.0,
            "ahead_voxels": int(ahead.sum()), "side_voxels": int(side.sum())}

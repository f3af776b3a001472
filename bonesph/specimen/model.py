"""The frozen particle specimen: rest configuration, materials and provenance.

Nothing in a :class:`Specimen` changes during a simulation; the solver keeps positions,
velocities and stresses in a separate state object.

Frame (docs/conventions.md): x, y across the block, z along the indentation axis,
pointing into the specimen. The bone block occupies [0, Lx] x [0, Ly] x [0, Lz]; z = 0
is the open face the indenter enters, z = Lz the supported bottom face. Resin particles
lie outside the bone block (x < 0, x > Lx, ...).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

__all__ = ["Specimen", "BONE", "RESIN", "MATERIAL_NAMES"]

BONE = 0
RESIN = 1
MATERIAL_NAMES = ("bone", "resin")


@dataclass(frozen=True, eq=False, kw_only=True)
class Specimen:
    """A particle model of a bone specimen.

    Attributes:
        positions: particle centres [mm], float64 shape (n, 3), columns x, y, z.
        volumes: particle volumes [mm^3], float64 shape (n,).
        material_ids: material of each particle (0 bone, 1 resin), uint8 shape (n,).
        bone_fraction: bone voxel fraction of each particle's pooling group, float32
            shape (n,) (1 for resin particles).
        lattice_index: integer lattice coordinates (i, j, k) of each particle, int32
            shape (n, 3); position = (index + 0.5) * spacing.
        spacing_mm: particle spacing along x, y, z [mm].
        bone_box_mm: ((x0, y0, z0), (x1, y1, z1)) corners of the bone block [mm].
        provenance: source, command, pooling and segmentation settings, voxel size,
            morphometry, bonesph version, creation time.
    """

    positions: np.ndarray
    volumes: np.ndarray
    material_ids: np.ndarray
    bone_fraction: np.ndarray
    lattice_index: np.ndarray
    spacing_mm: tuple[float, float, float]
    bone_box_mm: tuple[tuple[float, float, float], tuple[float, float, float]]
    provenance: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        n = self.positions.shape[0]
        if self.positions.shape != (n, 3):
            raise ValueError(f"positions must have shape (n, 3), got {self.positions.shape}")
        for name in ("volumes", "material_ids", "bone_fraction"):
            if getattr(self, name).shape != (n,):
                raise ValueError(f"{name} must have shape ({n},), got {getattr(self, name).shape}")
        if self.lattice_index.shape != (n, 3):
            raise ValueError(f"lattice_index must have shape ({n}, 3)")
        for a in (self.positions, self.volumes, self.material_ids, self.bone_fraction, self.lattice_index):
            a.setflags(write=False)

    @property
    def particle_count(self) -> int:
        """Number of particles."""
        return int(self.positions.shape[0])

    @property
    def bounds_mm(self) -> tuple[tuple[float, ...], tuple[float, ...]]:
        """((xmin, ymin, zmin), (xmax, ymax, zmax)) of the particle centres [mm]."""
        if self.particle_count == 0:
            return ((0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
        return (tuple(float(v) for v in self.positions.min(axis=0)),
                tuple(float(v) for v in self.positions.max(axis=0)))

    def counts_per_material(self) -> dict[str, int]:
        """Particle count of each material, by name."""
        counts = np.bincount(self.material_ids, minlength=len(MATERIAL_NAMES))
        return {name: int(counts[i]) for i, name in enumerate(MATERIAL_NAMES)}

    def summary(self) -> dict:
        """JSON-ready description (what ``bonesph specimen info --json`` prints)."""
        sp = list(self.spacing_mm)
        return {
            "particle_count": self.particle_count,
            "spacing_mm": sp[0] if max(sp) - min(sp) < 1e-12 * max(sp) else sp,
            "bounds_mm": [list(b) for b in self.bounds_mm],
            "bone_box_mm": [list(b) for b in self.bone_box_mm],
            "particles_per_material": self.counts_per_material(),
            "total_volume_mm3": float(self.volumes.sum()),
            "bone_volume_mm3": float(self.volumes[self.material_ids == BONE].sum()),
            "provenance": self.provenance,
        }

"""The voxel volume that flows from a reader (or the synthetic generator) to the
particle model and the morphometry.

Layout (see docs/conventions.md): ``data`` is indexed ``[z, y, x]`` (slice-major, as
scanners write slices), z being the indentation axis. ``spacing_mm`` gives the voxel
size along each array axis, in the same order ``(dz, dy, dx)``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from bonesph.errors import InputError

__all__ = ["Volume"]


@dataclass(frozen=True, eq=False)
class Volume:
    """A 3-D scalar image with its voxel size.

    Attributes:
        data: voxel values, shape (nz, ny, nx); greyscale (any integer or float type)
            or binary (bool, True = bone).
        spacing_mm: voxel size along (z, y, x) [mm].
        source: where the volume came from (file path or generator description).
        origin_mm: position of the centre of voxel [0, 0, 0] along (z, y, x) [mm].
        metadata: free-form provenance (reader name, header fields).
    """

    data: np.ndarray
    spacing_mm: tuple[float, float, float]
    source: str = ""
    origin_mm: tuple[float, float, float] = (0.0, 0.0, 0.0)
    metadata: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        if self.data.ndim != 3:
            raise InputError(
                f"{self.source or 'volume'}: expected a 3-D volume, got {self.data.ndim}-D "
                f"data of shape {self.data.shape}",
                "give a stack of slices (a 3-D file, a folder of slices, or a multipage TIFF)",
            )
        if len(self.spacing_mm) != 3:
            raise InputError(f"voxel size must have 3 components, got {self.spacing_mm}")
        sp = tuple(float(s) for s in self.spacing_mm)
        if not all(np.isfinite(s) and s > 0 for s in sp):
            raise InputError(
                f"{self.source or 'volume'}: voxel size {sp} mm is not positive",
                "pass the voxel size with --voxel-size MM",
            )
        object.__setattr__(self, "spacing_mm", sp)
        object.__setattr__(self, "origin_mm", tuple(float(o) for o in self.origin_mm))

    @property
    def shape(self) -> tuple[int, int, int]:
        """Number of voxels along (z, y, x)."""
        return tuple(int(s) for s in self.data.shape)  # type: ignore[return-value]

    @property
    def extent_mm(self) -> tuple[float, float, float]:
        """Edge lengths of the volume along (z, y, x) [mm]."""
        return tuple(n * s for n, s in zip(self.shape, self.spacing_mm))  # type: ignore[return-value]

    @property
    def is_binary(self) -> bool:
        """True when the data are already segmented (bool dtype)."""
        return self.data.dtype == np.bool_

    def with_data(self, data: np.ndarray, **changes) -> "Volume":
        """A copy holding ``data`` with the same spacing, origin and source."""
        kw = dict(spacing_mm=self.spacing_mm, source=self.source,
                  origin_mm=self.origin_mm, metadata=dict(self.metadata))
        kw.update(changes)
        return Volume(data=data, **kw)

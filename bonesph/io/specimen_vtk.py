"""ParaView export of a particle specimen."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from bonesph.io.vtk import write_vtp
from bonesph.specimen.model import Specimen

__all__ = ["export_specimen_vtp"]


def export_specimen_vtp(path: str | Path, specimen: Specimen) -> Path:
    """Write the specimen's particles as .vtp with material_id, volume_mm3, bone_fraction.

    Show them in ParaView with the "Point Gaussian" representation, radius = spacing / 2.
    """
    return write_vtp(path, specimen.positions, {
        "material_id": specimen.material_ids.astype(np.uint8),
        "volume_mm3": specimen.volumes.astype(np.float32),
        "bone_fraction": specimen.bone_fraction.astype(np.float32),
    })

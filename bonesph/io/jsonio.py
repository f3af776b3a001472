"""JSON out: one lenient encoder for results and command output, and atomic files.

(Specimen provenance, which is read back, uses the strict encoder of
bonesph.io.specimen_file instead.)"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from bonesph.io.atomic import atomic_path

__all__ = ["json_default", "write_json"]


def json_default(o):
    """NumPy scalars and arrays, tuples and sets as JSON values; anything else as str."""
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, (tuple, set)):
        return list(o)
    return str(o)


def write_json(path: Path, obj) -> None:
    """JSON, atomically."""
    with atomic_path(path) as tmp:
        tmp.write_text(json.dumps(obj, indent=2, default=json_default) + "\n", encoding="utf-8")

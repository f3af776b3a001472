"""What a run writes while it runs, so that a kill at any moment leaves readable results
and ``--resume`` can continue: the force log (CSV, one flushed row per sample), the
checkpoint (HDF5, written under a temporary name and renamed), and the run record.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import h5py
import numpy as np

from bonesph.errors import InputError
from bonesph.io.atomic import atomic_path
from bonesph.sph.model import State

__all__ = ["FORCE_COLUMNS", "ForceLog", "read_force_log", "save_checkpoint", "load_checkpoint"]

#: force_displacement.csv columns (units in the names; energies in mJ = N mm).
FORCE_COLUMNS = ("step", "time_s", "displacement_mm", "force_N", "n_contact", "kinetic_mJ", "internal_mJ",
                 "plastic_mJ", "viscous_mJ", "friction_mJ", "external_mJ", "balance_error_rel")

CHECKPOINT_FORMAT = "bonesph-checkpoint"


class ForceLog:
    """The force-displacement CSV, appended one row at a time and flushed, so a killed
    run keeps every complete row (a torn last line is dropped on reading)."""

    def __init__(self, path: Path, *, keep_rows: int | None = None) -> None:
        """Open ``path``; with ``keep_rows`` keep that many data rows of an existing file
        (resume), else start a new file."""
        self.path = Path(path)
        if keep_rows is None or not self.path.exists():
            with open(self.path, "w", encoding="utf-8") as f:
                f.write(",".join(FORCE_COLUMNS) + "\n")
            self.rows = 0
        else:
            with open(self.path, encoding="utf-8") as f:
                lines = f.read().splitlines()
            body = [ln for ln in lines[1:] if ln.count(",") == len(FORCE_COLUMNS) - 1]
            if len(body) < keep_rows:
                raise InputError(f"{self.path} has {len(body)} rows but the checkpoint expects {keep_rows}",
                                 "the run folder is inconsistent: start the run again in a new folder")
            tmp = self.path.with_suffix(".csv.tmp")
            tmp.write_text("\n".join([lines[0]] + body[:keep_rows]) + "\n", encoding="utf-8")
            os.replace(tmp, self.path)
            self.rows = keep_rows
        self._f = open(self.path, "a", encoding="utf-8")

    def append(self, row: dict) -> None:
        """Write one sample (keys FORCE_COLUMNS)."""
        vals = []
        for c in FORCE_COLUMNS:
            v = row[c]
            vals.append(str(int(v)) if c in ("step", "n_contact") else f"{float(v):.10g}")
        self._f.write(",".join(vals) + "\n")
        self._f.flush()
        self.rows += 1

    def close(self) -> None:
        self._f.close()


def read_force_log(path: str | Path) -> dict[str, np.ndarray]:
    """The columns of a force_displacement.csv (complete rows only)."""
    path = Path(path)
    with open(path, encoding="utf-8") as f:
        lines = f.read().splitlines()
    if not lines:
        return {c: np.empty(0) for c in FORCE_COLUMNS}
    header = lines[0].split(",")
    rows = [ln.split(",") for ln in lines[1:] if ln.count(",") == len(header) - 1]
    arr = np.array(rows, dtype=np.float64).reshape(-1, len(header))
    return {c: arr[:, k] for k, c in enumerate(header)}


_STATE_ARRAYS = ("x", "v", "rho", "sig", "mat", "acc", "f_contact", "prescribed_force_n")
_STATE_SCALARS = ("t", "step", "dt", "indenter_offset_mm", "indenter_speed", "indenter_force_n", "n_contact")


def save_checkpoint(path: Path, state: State, progress: dict) -> None:
    """The state and the run's bookkeeping (``progress``: JSON-able) in one HDF5 file,
    written atomically."""
    with atomic_path(path) as tmp:
        with h5py.File(tmp, "w") as h:
            h.attrs["format"] = CHECKPOINT_FORMAT
            h.attrs["format_version"] = 1
            g = h.create_group("state")
            for k in _STATE_ARRAYS:
                g.create_dataset(k, data=np.asarray(getattr(state, k)))
            for k in _STATE_SCALARS:
                g.attrs[k] = getattr(state, k)
            g.attrs["energy"] = json.dumps(state.energy)
            h.attrs["progress"] = json.dumps(progress)


def load_checkpoint(path: Path) -> tuple[State, dict]:
    """(state, progress) of :func:`save_checkpoint`.

    Raises:
        InputError: not a bonesph checkpoint.
    """
    try:
        with h5py.File(path, "r") as h:
            if h.attrs.get("format") != CHECKPOINT_FORMAT:
                raise InputError(f"{path} is not a bonesph checkpoint", "resume from the run folder bonesph wrote")
            g = h["state"]
            kw = {k: g[k][()] for k in _STATE_ARRAYS}
            for k in _STATE_SCALARS:
                v = g.attrs[k]
                kw[k] = int(v) if k in ("step", "n_contact") else float(v)
            kw["energy"] = json.loads(g.attrs["energy"])
            progress = json.loads(h.attrs["progress"])
    except OSError as exc:
        raise InputError(f"cannot read the checkpoint {path}: {exc}", "start the run again in a new folder") from None
    return State(**kw), progress

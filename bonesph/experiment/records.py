"""What a run writes while it runs, so that a kill at any moment leaves readable results
and ``--resume`` can continue: the force log (CSV, one flushed row per sample), the
checkpoint (HDF5, written under a temporary name and renamed), and the run's progress
(:class:`RunProgress`, stored in the checkpoint beside the state).

A checkpoint's layout: attributes ``format`` ("bonesph-checkpoint"), ``format_version``
(of the HDF5 layout) and ``progress`` (:meth:`RunProgress.to_json`, carrying its own
``version``: :data:`RunProgress.FORMAT_VERSION`); group ``state`` (the State's arrays as
datasets, its scalars and energy ledger as attributes).
"""

from __future__ import annotations

import dataclasses
import json
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import ClassVar, TypedDict

import h5py
import numpy as np

from bonesph.errors import InputError
from bonesph.io.atomic import atomic_path
from bonesph.sph.model import ENERGY_TERMS, State

__all__ = ["FORCE_COLUMNS", "ForceLog", "read_force_log", "RunProgress", "FrameEntry", "SnapshotEntry",
           "save_checkpoint", "load_checkpoint"]

#: force_displacement.csv columns (units in the names; energies in mJ = N mm).
#: force_N is the indentation force (the bone's push on the implant along -z); force_x_N,
#: force_y_N the bone's force on it across the axis; torque_Nmm its torque about the axis;
#: angle_deg the implant's rotation about its axis; segment the motion segment the row's
#: step belonged to (bonesph.sph.motion; 0 for a plain push) and path_mm the indenter's
#: path so far (what a run in phases schedules its outputs on).
FORCE_COLUMNS = ("step", "time_s", "displacement_mm", "force_N", "n_contact", "kinetic_mJ", "internal_mJ",
                 "plastic_mJ", "viscous_mJ", "friction_mJ", "external_mJ", "balance_error_rel", "force_x_N",
                 "force_y_N", "torque_Nmm", "angle_deg", "segment", "path_mm")

CHECKPOINT_FORMAT = "bonesph-checkpoint"


class ForceLog:
    """The force-displacement CSV, appended one row at a time and flushed, so a killed
    run keeps every complete row (a torn last line is dropped on reading)."""

    def __init__(self, path: Path, *, keep_rows: int | None = None) -> None:
        """Open ``path``; with ``keep_rows`` keep that many data rows of an existing file
        (resume), else start a new file."""
        self.path = Path(path)
        self.columns = FORCE_COLUMNS
        if keep_rows is None or not self.path.exists():
            with open(self.path, "w", encoding="utf-8") as f:
                f.write(",".join(FORCE_COLUMNS) + "\n")
            self.rows = 0
        else:
            with open(self.path, encoding="utf-8") as f:
                lines = f.read().splitlines()
            # a log begun by an earlier bonesph keeps its own columns (a prefix of these)
            header = lines[0].split(",") if lines else list(FORCE_COLUMNS)
            if header != list(FORCE_COLUMNS[:len(header)]):
                raise InputError(f"{self.path} has the columns {', '.join(header)}, which this bonesph cannot "
                                 "continue", "start the run again in a new folder")
            self.columns = tuple(header)
            body = [ln for ln in lines[1:] if ln.count(",") == len(header) - 1]
            if len(body) < keep_rows:
                raise InputError(f"{self.path} has {len(body)} rows but the checkpoint expects {keep_rows}",
                                 "the run folder is inconsistent: start the run again in a new folder")
            tmp = self.path.with_suffix(".csv.tmp")
            tmp.write_text("\n".join([lines[0]] + body[:keep_rows]) + "\n", encoding="utf-8")
            os.replace(tmp, self.path)
            self.rows = keep_rows
        self._f = open(self.path, "a", encoding="utf-8")

    def append(self, row: dict) -> None:
        """Write one sample (keys FORCE_COLUMNS; a resumed older log takes its own)."""
        vals = []
        for c in self.columns:
            v = row[c]
            vals.append(str(int(v)) if c in ("step", "n_contact", "segment") else f"{float(v):.10g}")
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


class FrameEntry(TypedDict):
    """One video frame written: ``frames/<file>``, at indenter displacement ``depth_mm``
    past contact [mm]."""

    file: str
    depth_mm: float


class SnapshotEntry(TypedDict):
    """One ParaView snapshot written: ``file`` (relative to the run folder), at
    displacement ``depth_mm`` past contact [mm] and simulated time ``time_s`` [s]."""

    file: str
    depth_mm: float
    time_s: float


@dataclass(kw_only=True)
class RunProgress:
    """The run's bookkeeping between steps: what has been written, when each output is
    next due, the quasi-static check so far. The loop advances it in place; a checkpoint
    stores it beside the state, so a resumed run carries on from the same record.

    Displacements are the indenter's travel past contact [mm] (negative before contact),
    the ``d`` of the run loop; "due at" means written at the first sample with
    ``d >= `` the value.
    """

    #: the record's layout; a checkpoint whose record carries another (or none) cannot
    #: be resumed. Bump it whenever a field is added, removed, renamed or changes meaning.
    FORMAT_VERSION: ClassVar[int] = 1

    model_fingerprint: str
    """Digest of the model's particles (run.model_fingerprint): the checkpoint's state
    fits only this model."""
    next_sample_mm: float
    """Displacement at which the next force_displacement.csv row is due [mm]."""
    next_checkpoint_mm: float
    """Displacement at which the next checkpoint is due [mm]."""
    rows: int = 0
    """Rows written to force_displacement.csv (a resume truncates the log to these)."""
    next_snapshot_mm: float = 0.0
    """Displacement at which the next ParaView snapshot is due [mm]."""
    next_frame_mm: float = 0.0
    """Displacement at which the next video frame is due [mm]."""
    next_density_mm: float = 0.0
    """Displacement at which the next density volume and compaction map are due [mm]."""
    snapshots: list[SnapshotEntry] = field(default_factory=list)
    """The snapshots written, in order (snapshots.pvd lists them)."""
    frames: list[FrameEntry] = field(default_factory=list)
    """The video frames written, in order (compaction.mp4 or .gif is made from them)."""
    compaction_by_depth: list[dict] = field(default_factory=list)
    """At each density volume: the compaction figure of merit
    (bonesph.analysis.compaction.figure_of_merit: gains [-], bolus index [-]) and its
    ``depth_mm`` [mm] (summary.json's compaction.by_depth)."""
    zeroed: bool = False
    """Whether the force has reached loading.zero_force_n (the re-zeroing point)."""
    zero_displacement_mm: float | None = None
    """Displacement at which it did [mm]; None until then."""
    ke_samples: int = 0
    """Force samples checked for quasi-statics (those from the re-zeroing point on)."""
    ke_samples_over: int = 0
    """Of them, those with kinetic / internal energy above loading.kinetic_limit."""
    ke_ratio_max: float = 0.0
    """Largest kinetic / internal energy over the checked samples [-]."""
    ke_ratio_max_from_1mm: float | None = None
    """The same from 1 mm past the re-zeroing point on [-]; None before that."""
    ke_warned: bool = False
    """Whether the not-quasi-static note has been given (it is given once)."""
    ejected_particles_held: int = 0
    """Most particles held at once as ejecta (run._Stepper.catch_ejecta)."""
    steps_run: int = 0
    """Solver steps taken by this run's calls, all resumes together."""
    wall_s: float = 0.0
    """Wall time of the run's calls so far, up to the last checkpoint or the end [s]."""

    def to_json(self) -> str:
        """The record as a JSON object, with ``version`` = FORMAT_VERSION."""
        return json.dumps({"version": self.FORMAT_VERSION, **dataclasses.asdict(self)})

    @classmethod
    def from_json(cls, text: str, *, source: str = "the checkpoint") -> RunProgress:
        """The record of :meth:`to_json`.

        Args:
            text: the JSON object.
            source: what it was read from, for the error message (e.g. the file).

        Raises:
            InputError: the record has no version or another one than FORMAT_VERSION (a
                checkpoint of an older or newer bonesph), or its fields are not this
                version's.
        """
        data = json.loads(text)
        restart = "start the run again without --resume (in a new folder, or after deleting this one)"
        version = data.pop("version", None) if isinstance(data, dict) else None
        if version is None:
            raise InputError(f"{source} was written by an older bonesph (no run-record version)", restart)
        if version != cls.FORMAT_VERSION:
            raise InputError(f"{source} holds run-record version {version}; this bonesph reads version "
                             f"{cls.FORMAT_VERSION}", f"resume with the bonesph that wrote it, or {restart}")
        names = {f.name for f in dataclasses.fields(cls)}
        if set(data) != names:
            odd = sorted(set(data) ^ names)
            raise InputError(f"{source}: the run record's fields do not match version {version} ({', '.join(odd)})",
                             f"the checkpoint is damaged: {restart}")
        return cls(**data)


_STATE_ARRAYS = ("x", "v", "rho", "sig", "mat", "acc", "f_contact", "prescribed_force_n")
_STATE_SCALARS = ("t", "step", "dt", "indenter_offset_mm", "indenter_speed", "indenter_force_n", "n_contact",
                  "indenter_angle_rad", "indenter_omega_rad_s", "indenter_torque_nmm", "indenter_segment",
                  "indenter_segment_t0", "indenter_path_mm")
#: scalars a checkpoint of an earlier bonesph may lack: their rest values
_STATE_SCALAR_DEFAULTS = {"indenter_angle_rad": 0.0, "indenter_omega_rad_s": 0.0, "indenter_torque_nmm": 0.0,
                          "indenter_segment": 0, "indenter_segment_t0": 0.0, "indenter_path_mm": 0.0}
#: the indenter's vectors (3,), kept as attributes; an earlier checkpoint's: zero
_STATE_VECTORS = ("indenter_velocity_mm_s", "indenter_lateral_mm", "indenter_force_vector_n")


def save_checkpoint(path: Path, state: State, progress: RunProgress) -> None:
    """The state and the run's progress record in one HDF5 file, written atomically."""
    with atomic_path(path) as tmp:
        with h5py.File(tmp, "w") as h:
            h.attrs["format"] = CHECKPOINT_FORMAT
            h.attrs["format_version"] = 1
            g = h.create_group("state")
            for k in _STATE_ARRAYS:
                g.create_dataset(k, data=np.asarray(getattr(state, k)))
            for k in _STATE_SCALARS:
                g.attrs[k] = getattr(state, k)
            for k in _STATE_VECTORS:
                g.attrs[k] = np.asarray(getattr(state, k), dtype=np.float64)
            g.attrs["energy"] = json.dumps(state.energy)
            h.attrs["progress"] = progress.to_json()


def load_checkpoint(path: Path) -> tuple[State, RunProgress]:
    """(state, progress) of :func:`save_checkpoint`.

    Raises:
        InputError: not a bonesph checkpoint, or one whose run record is of another
            version (:meth:`RunProgress.from_json`).
    """
    try:
        with h5py.File(path, "r") as h:
            if h.attrs.get("format") != CHECKPOINT_FORMAT:
                raise InputError(f"{path} is not a bonesph checkpoint", "resume from the run folder bonesph wrote")
            g = h["state"]
            kw = {k: g[k][()] for k in _STATE_ARRAYS}
            for k in _STATE_SCALARS:
                v = g.attrs[k] if k in g.attrs or k not in _STATE_SCALAR_DEFAULTS else _STATE_SCALAR_DEFAULTS[k]
                kw[k] = int(v) if k in ("step", "n_contact", "indenter_segment") else float(v)
            for k in _STATE_VECTORS:
                kw[k] = np.asarray(g.attrs[k], dtype=np.float64) if k in g.attrs else np.zeros(3)
            # a checkpoint from before a ledger term was added: that term is 0 so far
            saved = json.loads(g.attrs["energy"])
            kw["energy"] = {**{k: 0.0 for k in ENERGY_TERMS}, **saved}
            if "indenter_work" not in saved:  # before it was split off: all external work was the indenter's
                kw["energy"]["indenter_work"] = float(saved.get("external_work", 0.0))
            text = h.attrs["progress"]
    except OSError as exc:
        raise InputError(f"cannot read the checkpoint {path}: {exc}", "start the run again in a new folder") from None
    return State(**kw), RunProgress.from_json(text, source=f"{Path(path).name} in {Path(path).parent}")

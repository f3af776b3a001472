"""The run's progress record (records.RunProgress) and the checkpoint that stores it."""

from __future__ import annotations

import json
import math

import h5py
import numpy as np
import pytest

from bonesph.errors import InputError


def _record():
    """A record partway through a run: every field away from its default."""
    from bonesph.experiment.records import RunProgress

    return RunProgress(
        model_fingerprint="ab" * 20, next_sample_mm=0.32, next_checkpoint_mm=0.4, rows=17,
        next_snapshot_mm=0.45, next_frame_mm=0.35, next_density_mm=0.45,
        snapshots=[{"file": "snapshots/snapshot_0000.vtp", "depth_mm": 0.0, "time_s": 1.5e-5}],
        frames=[{"file": "frame_0000.npy", "depth_mm": 0.0}, {"file": "frame_0001.npy", "depth_mm": 0.1000001}],
        compaction_by_depth=[{"ahead_gain": 0.01, "side_gain": -0.02, "ratio_ahead_to_side": None,
                              "bolus_index": 1.0, "depth_mm": 0.0}],
        zeroed=True, zero_displacement_mm=0.04081632653061224, ke_samples=9, ke_samples_over=3,
        ke_ratio_max=math.inf, ke_ratio_max_from_1mm=0.0123, ke_warned=True, ejected_particles_held=2,
        steps_run=431, wall_s=12.75)


def _state(n: int = 5):
    from bonesph.sph.model import State

    rng = np.random.default_rng(1)
    return State(x=rng.random((n, 3)), v=rng.random((n, 3)), rho=rng.random(n), sig=rng.random((n, 3, 3)),
                 mat=rng.random((n, 1)), acc=rng.random((n, 3)), f_contact=rng.random((n, 3)), t=1e-4, step=431,
                 dt=2e-7, indenter_offset_mm=0.17, indenter_speed=4610.0, indenter_force_n=0.3, n_contact=4)


def test_record_round_trips_through_json_and_the_checkpoint(tmp_path):
    """Every field comes back equal, floats bit for bit (a resumed run continues the
    same schedule), None and inf included."""
    from bonesph.experiment.records import RunProgress, load_checkpoint, save_checkpoint

    rec = _record()
    again = RunProgress.from_json(rec.to_json())
    assert again == rec
    assert json.loads(rec.to_json())["version"] == RunProgress.FORMAT_VERSION

    st = _state()
    save_checkpoint(tmp_path / "checkpoint.h5", st, rec)
    st2, rec2 = load_checkpoint(tmp_path / "checkpoint.h5")
    assert rec2 == rec and rec2 is not rec
    assert st2.step == st.step and st2.indenter_offset_mm == st.indenter_offset_mm
    np.testing.assert_array_equal(st2.x, st.x)


def test_checkpoint_from_before_the_indenter_work_term_reads_it_as_the_external_work(tmp_path):
    """A checkpoint written before the ledger split the indenter's work off the external
    work: every joule of external work then came through the indenter (platens were booked
    as penalty energy), so the resumed ledger balances as it did when it was written."""
    from bonesph.experiment.records import load_checkpoint, save_checkpoint

    st = _state()
    st.energy.update(external_work=2.5, contact_work=2.0, friction_dissipation=0.25, indenter_work=0.0)
    path = tmp_path / "checkpoint.h5"
    save_checkpoint(path, st, _record())
    old = {k: v for k, v in st.energy.items() if k != "indenter_work"}
    with h5py.File(path, "r+") as h:
        h["state"].attrs["energy"] = json.dumps(old)
    st2, _ = load_checkpoint(path)
    assert st2.energy["indenter_work"] == 2.5 and st2.energy["external_work"] == 2.5
    # a checkpoint that has the term keeps its own value (a platen run: 0)
    save_checkpoint(path, st, _record())
    assert load_checkpoint(path)[0].energy["indenter_work"] == 0.0


def test_fresh_record_defaults():
    from bonesph.experiment.records import RunProgress

    rec = RunProgress(model_fingerprint="f", next_sample_mm=-0.1, next_checkpoint_mm=0.25)
    assert rec.rows == 0 and rec.frames == [] and rec.zero_displacement_mm is None
    assert rec.ke_ratio_max_from_1mm is None and not rec.zeroed
    assert RunProgress.from_json(rec.to_json()) == rec
    other = RunProgress(model_fingerprint="f", next_sample_mm=-0.1, next_checkpoint_mm=0.25)
    other.frames.append({"file": "frame_0000.npy", "depth_mm": 0.0})
    assert rec.frames == []  # the lists are not shared between records


def _rewrite_progress(path, progress: dict) -> None:
    with h5py.File(path, "r+") as h:
        h.attrs["progress"] = json.dumps(progress)


def test_checkpoint_of_the_old_unversioned_format_is_refused(tmp_path):
    """A checkpoint of bonesph before the typed record held a bare dict (old key names,
    no version): resuming it stops with the problem and the fix."""
    from bonesph.experiment.records import load_checkpoint, save_checkpoint

    path = tmp_path / "checkpoint.h5"
    save_checkpoint(path, _state(), _record())
    _rewrite_progress(path, {"rows": 17, "next_sample": 0.32, "next_checkpoint": 0.4, "next_snapshot": 0.45,
                             "next_frame": 0.35, "next_density": 0.45, "snapshots": [], "frames": [],
                             "density": [], "zeroed": False, "ke_ratio_max": 0.0, "ke_samples_over": 0,
                             "ke_samples": 0, "ke_warned": False, "wall_s": 1.0, "steps_run": 431,
                             "model_fingerprint": "ab" * 20})
    with pytest.raises(InputError, match=r"checkpoint\.h5 .*older bonesph \(no run-record version\)") as err:
        load_checkpoint(path)
    assert "start the run again without --resume" in err.value.fix


def test_checkpoint_of_another_version_or_with_other_fields_is_refused(tmp_path):
    from bonesph.experiment.records import RunProgress, load_checkpoint, save_checkpoint

    path = tmp_path / "checkpoint.h5"
    save_checkpoint(path, _state(), _record())
    good = json.loads(_record().to_json())
    _rewrite_progress(path, {**good, "version": RunProgress.FORMAT_VERSION + 1})
    with pytest.raises(InputError, match=f"run-record version {RunProgress.FORMAT_VERSION + 1}") as err:
        load_checkpoint(path)
    assert "without --resume" in err.value.fix
    _rewrite_progress(path, {**good, "colour": "red"})
    with pytest.raises(InputError, match="colour"):
        load_checkpoint(path)
    del good["rows"]
    _rewrite_progress(path, good)
    with pytest.raises(InputError, match="rows"):
        load_checkpoint(path)

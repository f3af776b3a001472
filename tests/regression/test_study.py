"""The study and calibration layers through a local Dask cluster, on tiny blocks."""

from __future__ import annotations

import json

import numpy as np
import pytest

from bonesph.errors import InputError


def _study(shared_data, **study):
    return {
        "name": "tiny",
        "study": {"specimens": [1, 4], "measured": str(shared_data / "calibration_forces.csv"),
                  "specimens_csv": str(shared_data / "specimens.csv"), "seeds": 1, **study},
        "base": {"specimen": {"size_mm": [3.0, 3.0, 4.0], "jacket": "wall", "pool": 4},
                 "indenter": {"diameter_mm": 1.2},
                 "loading": {"depth_mm": 2.2, "zero_force_n": 0.3},
                 "output": {"density_mm": 1.1, "snapshot_mm": 1.1, "frame_mm": 0.5, "video": False}},
    }


@pytest.fixture(scope="module")
def client():
    from bonesph.experiment.study import dask_client

    c = dask_client(None, n_workers=2)
    yield c
    c.close()


def test_study_expansion_and_its_errors(shared_data):
    from bonesph.experiment.study import expand_study

    settings, cases = expand_study(_study(shared_data))
    assert [(n, r, c["indenter"]["tip"]) for n, r, c in cases] == [("specimen1-flat", 1, "flat"),
                                                                    ("specimen4-cone", 4, "cone")]
    assert cases[0][2]["specimen"]["specimen_row"] == 1
    with pytest.raises(InputError, match="not in"):
        expand_study(_study(shared_data, specimens=[9]))
    bad = _study(shared_data)
    bad["base"]["indenter"]["diameter_mm"] = 9.0
    with pytest.raises(InputError, match="not smaller than the specimen"):
        expand_study(bad)
    with pytest.raises(InputError, match="unknown key"):
        expand_study({**_study(shared_data), "sudy": {}})


def test_study_runs_every_synthetic_case_at_every_seed(shared_data):
    """[study] seeds (default 5) turns each synthetic case into one per seed; a case that
    sets its own seed runs once unless the study names seeds; bad seeds are refused."""
    from bonesph.experiment.study import DEFAULT_SEEDS, expand_study

    data = _study(shared_data)
    del data["study"]["seeds"]
    settings, cases = expand_study(data)
    assert settings["seeds"] == list(range(DEFAULT_SEEDS)) == [0, 1, 2, 3, 4]
    assert [n for n, _, _ in cases][:5] == [f"specimen1-flat-seed{k}" for k in range(5)] and len(cases) == 10
    assert [c["specimen"]["seed"] for _, _, c in cases[5:]] == [0, 1, 2, 3, 4]
    own = _study(shared_data)
    del own["study"]["seeds"]
    own["base"]["specimen"]["seed"] = 7
    assert [(n, c["specimen"]["seed"]) for n, _, c in expand_study(own)[1]] == [("specimen1-flat", 7),
                                                                             ("specimen4-cone", 7)]
    _, cases = expand_study(_study(shared_data, seeds=[3, 9]))
    assert [n for n, _, _ in cases] == ["specimen1-flat-seed3", "specimen1-flat-seed9", "specimen4-cone-seed3",
                                        "specimen4-cone-seed9"]
    for bad in (0, [1, 1], [-1], "five"):
        with pytest.raises(InputError, match="seeds"):
            expand_study(_study(shared_data, seeds=bad))


def test_study_runs_skips_done_cases_and_writes_predicted_forces(shared_data, tmp_path, client):
    from bonesph.analysis.agreement import read_forces
    from bonesph.experiment.study import run_study

    out = tmp_path / "study"
    res = run_study(_study(shared_data), out, client=client, echo=lambda s: None)
    assert all(c["status"] == "complete" for c in res["cases"].values())
    pred = read_forces(out / "predicted_forces.csv")
    assert set(pred.specimen.tolist()) <= {1, 4} and len(pred) >= 1
    assert np.all(np.isin(pred.displacement_mm, [1.0, 2.0]))
    import csv

    lines = [ln for ln in (out / "predicted_bands.csv").read_text().splitlines() if not ln.startswith("#")]
    bands = list(csv.DictReader(lines))
    assert list(bands[0]) == ["specimen", "tip", "displacement_mm", "force_p05_N", "force_median_N", "force_p95_N",
                              "seeds"]
    assert all(b["seeds"] == "1" and b["force_p05_N"] == b["force_p95_N"] == b["force_median_N"] for b in bands)
    assert len(list((out / "specimens").glob("*.h5"))) == 2
    # the report: one self-contained page (images inlined) with each specimen's compaction
    # map nearest every 2 mm (these runs reach 2.2-3.1 mm past contact, maps every 1.1 mm)
    page = (out / "report" / "report.html").read_text()
    assert 2 <= page.count('class="map"') <= 4 and "specimen 1 " in page and "specimen 4 " in page
    assert "src=\"data:image/png;base64," in page and "<img src=\"scatter" not in page
    # a re-run finds both cases complete and keeps them
    stamp = (out / "cases" / "specimen1-flat" / "summary.json").stat().st_mtime_ns
    run_study(_study(shared_data), out, client=client, echo=lambda s: None)
    assert (out / "cases" / "specimen1-flat" / "summary.json").stat().st_mtime_ns == stamp
    # --collect-only runs nothing: a case left unfinished is reported "not run" and kept as
    # it is, and the outputs hold only the complete cases (a study stopped part-way)
    other = next(n for n in res["cases"] if n.startswith("specimen4"))
    rec = out / "cases" / other / "run.json"
    rec.write_text(json.dumps({**json.loads(rec.read_text()), "status": "running"}))
    (out / "predicted_forces.csv").unlink()
    got = run_study(_study(shared_data), out, collect_only=True, echo=lambda s: None)
    assert got["cases"][other]["status"] == "not run" and got["cases"]["specimen1-flat"]["status"] == "complete"
    assert set(read_forces(out / "predicted_forces.csv").specimen.tolist()) == {1}
    assert json.loads(rec.read_text())["status"] == "running"
    with pytest.raises(InputError, match="holds no cases/ folder"):
        run_study(_study(shared_data), tmp_path / "nowhere", collect_only=True, echo=lambda s: None)


@pytest.mark.slow  # 23 s (a study stopped mid-run); the resume of finished cases stays in the default run
def test_stopped_study_marks_its_running_cases_interrupted(shared_data, tmp_path, client):
    """SIGTERM to the study process: the workers cannot catch it (cases run off their main
    thread), so the study marks each case still 'running' as 'interrupted', re-raises,
    and a re-run of the study completes the case."""
    import os
    import signal
    import threading
    import time

    from bonesph.experiment.study import dask_client, run_study

    out = tmp_path / "study"
    rec = out / "cases" / "specimen1-flat" / "run.json"
    data = _study(shared_data, specimens=[1])
    data["base"]["loading"]["depth_mm"] = 1.2

    def stop_when_running():
        t_end = time.time() + 300
        while time.time() < t_end:
            try:
                if json.loads(rec.read_text())["status"] == "running":
                    break
            except (OSError, ValueError, KeyError):
                pass
            time.sleep(0.02)
        os.kill(os.getpid(), signal.SIGTERM)

    own = dask_client(None, n_workers=1)  # closed after the stop: the case's worker dies with it
    watcher = threading.Thread(target=stop_when_running, daemon=True)
    watcher.start()
    try:
        with pytest.raises(KeyboardInterrupt):
            run_study(data, out, client=own, echo=lambda s: None)
    finally:
        own.close()
    watcher.join()
    assert json.loads(rec.read_text())["status"] == "interrupted"
    res = run_study(data, out, client=client, echo=lambda s: None)
    assert res["cases"]["specimen1-flat"]["status"] == "complete"
    assert json.loads(rec.read_text())["status"] == "complete"


def test_failed_case_is_reported_not_dropped(shared_data, tmp_path, client):
    """A case that cannot run (its specimen file is not a specimen) is retried, then
    reported as failed in study_summary.json."""
    from bonesph.experiment.study import run_study

    junk = tmp_path / "junk.h5"
    junk.write_bytes(b"not hdf5")
    data = _study(shared_data)
    data["cases"] = [{"name": "broken", "specimen_row": 1, "overrides": {"specimen": {"source": "file",
                                                                                       "path": str(junk)}}}]
    res = run_study(data, tmp_path / "s", client=client, echo=lambda s: None)
    assert res["cases"]["broken"]["status"] == "failed" and res["cases"]["broken"]["error"]
    summary = json.loads((tmp_path / "s" / "study_summary.json").read_text())
    assert summary["cases"]["broken"]["status"] == "failed"


def test_calibration_scale_is_closed_form(shared_data, tmp_path, client):
    """One trial fits the stress scale exactly: the material file it writes, applied to a
    fresh run, reproduces the trial's scaled error (force similarity)."""
    from bonesph.analysis.agreement import read_forces, write_forces
    from bonesph.experiment.calibrate import calibrate

    # the tiny runs reach 2.2 mm: keep the measured points they can predict (the
    # calibration counts a missing prediction as a 100 % error, the statistics skip it)
    m = read_forces(shared_data / "calibration_forces.csv")
    measured = tmp_path / "measured.csv"
    write_forces(measured, [(int(s), t, float(d), float(f)) for s, t, d, f in
                            zip(m.specimen, m.tip, m.displacement_mm, m.force_n) if d <= 1.0])
    # one specimen is enough for a closed-form scale (and halves the test's time)
    study = _study(shared_data, measured=str(measured), specimens=[1])
    study["base"]["loading"]["depth_mm"] = 1.5  # the points kept need no more (half the run time)
    res = calibrate(study, measured, tmp_path / "cal",
                    fit=["E", "f_y", "f_r"], max_iterations=0, client=client, echo=lambda s: None)
    assert res["trials"] == 1
    p = res["parameters"]
    # the scale multiplies E, f_y and f_r alike: their ratios are the defaults'
    assert p["youngs_modulus_mpa"] / p["yield_stress_mpa"] == pytest.approx(300.0 / 5.0, rel=1e-12)
    assert p["residual_stress_mpa"] / p["yield_stress_mpa"] == pytest.approx(0.2, rel=1e-12)
    assert p["yield_stress_mpa"] > 5.0  # the tiny blocks need a stiffer tissue to carry the study's forces
    text = (tmp_path / "cal" / "fitted_material.toml").read_text()
    assert "[materials.bone]" in text
    for name in ("trials.csv", "convergence.png", "calibration.json"):
        assert (tmp_path / "cal" / name).is_file()
    # a fresh study with the fitted material file scores the same error (the scaled run is the
    # trial's trajectory in rescaled time, so only round-off separates them; 2 points allowed)
    from bonesph.experiment.study import run_study

    data = _study(shared_data, measured=str(measured), specimens=[1])
    data["base"]["loading"]["depth_mm"] = 1.5
    data["base"]["materials"] = {"file": str(tmp_path / "cal" / "fitted_material.toml")}
    run_study(data, tmp_path / "check", client=client, echo=lambda s: None)
    pred = read_forces(tmp_path / "check" / "predicted_forces.csv")
    got = {(int(s), float(d)): float(f) for s, d, f in zip(pred.specimen, pred.displacement_mm, pred.force_n)}
    want = read_forces(measured)
    errs = [abs(got.get((int(s), float(d)), 0.0) - f) / f
            for s, d, f in zip(want.specimen, want.displacement_mm, want.force_n) if int(s) == 1]
    assert 100 * np.mean(errs) == pytest.approx(res["mape_percent"], abs=2.0)
    with pytest.raises(InputError, match="unknown parameter"):
        calibrate(_study(shared_data), measured, tmp_path / "x", fit=["G"],
                  client=client)

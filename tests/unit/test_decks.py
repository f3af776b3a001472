"""bonesph export abaqus / lammps: the decks parse back to the model they were written from."""

from __future__ import annotations

import shutil
import subprocess

import numpy as np
import pytest

from bonesph.errors import InputError


@pytest.fixture(scope="module")
def small(tmp_path_factory):
    from bonesph.experiment.assemble import build_experiment, build_specimen
    from bonesph.experiment.case import parse_case

    case = parse_case({
        "name": "deck", "specimen": {"source": "synthetic", "bv_tv": 0.25, "tb_th_mm": 0.22, "tb_sp_mm": 0.45,
                                     "size_mm": [2.2, 2.2, 2.5], "resin_mm": 0.14, "seed": 1},
        "indenter": {"tip": "cone", "diameter_mm": 1.0, "friction": 0.2},
        "loading": {"depth_mm": 0.8, "depth_from": "contact"}}, source="test")
    return case, build_experiment(case, build_specimen(case))


def test_abaqus_deck_reads_back_as_the_model(small, tmp_path):
    """Every particle is one PC3D element; the sections' characteristic lengths give back
    each particle's volume ((2 L)^3, to the 9 digits written); the bone's plastic table is
    its hardening table (flow stress against equivalent plastic strain, softening
    included); the fixed set, the friction and the indenter's speed are the model's."""
    from bonesph.io.decks import read_abaqus_summary, write_abaqus

    case, exp = small
    m = exp.model
    out = tmp_path / "model.inp"
    info = write_abaqus(case, exp, out)
    back = read_abaqus_summary(out)
    assert back["particles"] == m.n == info["particles"]
    assert back["total_volume_mm3"] == pytest.approx(float(m.volume0.sum()), rel=1e-7)
    bone = next(b for b in m.materials if b.name == "bone")
    k, s = bone.params.hardening_table
    np.testing.assert_allclose(np.array(back["materials"]["BONE"]["plastic"]), np.stack([k, s], 1), rtol=1e-8)
    assert back["materials"]["BONE"]["elastic"] == pytest.approx((bone.params.youngs_modulus_mpa,
                                                                  bone.params.poisson_ratio))
    assert sorted(back["nsets"]["FIXED"]) == sorted((np.asarray(m.loading.fixed) + 1).tolist())
    assert back["friction"] == pytest.approx(0.2) and back["velocity"] == pytest.approx(m.loading.indenter_speed_mm_s)
    assert "RESIN" in back["materials"]
    with pytest.raises(InputError, match=r"\.inp"):
        write_abaqus(case, exp, tmp_path / "model.txt")
    from bonesph.experiment.case import parse_case

    data = case.model_dump(mode="python")
    data["loading"] = {"phases": [{"kind": "push", "depth_mm": 0.5}]}
    phased = parse_case(data, source="test")
    with pytest.raises(InputError, match="phases"):
        write_abaqus(phased, exp, tmp_path / "p.inp")


def test_lammps_deck_reads_back_and_runs_where_lmp_is_installed(small, tmp_path):
    """The data file holds the bone particles with their volumes and masses (read back
    from the text); the input names the data file and the implant's STL; with lmp on the
    PATH the deck runs 20 steps (skipped otherwise: LAMMPS is GPL, a peer, not a
    dependency)."""
    from bonesph.io.decks import write_lammps

    case, exp = small
    m = exp.model
    info = write_lammps(case, exp, tmp_path / "lmp")
    lines = (tmp_path / "lmp" / "particles.data").read_text().splitlines()
    start = lines.index("Atoms # smd") + 2
    rows = np.array([ln.split() for ln in lines[start:] if ln.strip()], dtype=float)
    bone = np.sort(next(b for b in m.materials if b.name == "bone").idx)
    assert rows.shape == (bone.size, 13) and info["particles"] == bone.size
    assert rows[:, 3].sum() == pytest.approx(float(m.volume0[bone].sum()), rel=1e-7)
    assert rows[:, 4].sum() == pytest.approx(float(m.mass[bone].sum()), rel=1e-7)
    np.testing.assert_allclose(rows[:, 7:10], m.x0[bone], atol=1e-6)
    assert info["left_out_particles"] == m.n - bone.size > 0  # the resin jacket
    deck = (tmp_path / "lmp" / "in.bonesph").read_text()
    assert "read_data particles.data" in deck and "implant.stl" in deck and "*STRENGTH_LINEAR_PLASTIC 5 " in deck
    lmp = shutil.which("lmp")
    if lmp is None:
        pytest.skip("lmp is not on the PATH (the deck was checked as text)")
    r = subprocess.run([lmp, "-in", "in.bonesph", "-var", "steps", "20"], cwd=tmp_path / "lmp",
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stdout[-2000:]
    assert "Loop time" in r.stdout

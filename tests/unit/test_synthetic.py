"""Synthetic bone generator: reproducibility, BV/TV, anisotropy, input errors, targets table.

Small blocks (3 x 3 x 3 mm at 0.04 mm = 75^3 voxels): the fit then runs on the block
itself, a few trials of a fraction of a second each.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from bonesph.errors import InputError
from bonesph.specimen.synthetic import BoneTargets, SyntheticResult, generate, targets_from_specimens_csv

SHARED = Path(__file__).resolve().parents[2].parent / "shared"
SIZE = (3.0, 3.0, 3.0)
VOXEL = 0.04
TARGETS = BoneTargets(bv_tv=0.25, tb_th_mm=0.16, tb_sp_mm=0.36)


@pytest.fixture(scope="module")
def seed0() -> SyntheticResult:
    return generate(TARGETS, size_mm=SIZE, voxel_size_mm=VOXEL, seed=0)


def test_same_seed_gives_identical_volume(seed0):
    again = generate(TARGETS, size_mm=SIZE, voxel_size_mm=VOXEL, seed=0)
    assert again.volume.data.dtype == np.bool_
    assert np.array_equal(again.volume.data, seed0.volume.data)
    assert again.knobs == seed0.knobs


def test_different_seed_gives_different_volume(seed0):
    other = generate(TARGETS, size_mm=SIZE, voxel_size_mm=VOXEL, seed=1)
    differ = np.count_nonzero(other.volume.data != seed0.volume.data) / other.volume.data.size
    assert differ > 0.1  # independent structures disagree on ~2 phi (1 - phi) = 37 % of voxels


def test_block_shape_spacing_and_targets_met(seed0):
    vol = seed0.volume
    assert vol.shape == (75, 75, 75)  # (z, y, x)
    assert vol.spacing_mm == (VOXEL, VOXEL, VOXEL)
    m = seed0.measured
    assert m is not None
    assert abs(m.bv_tv - TARGETS.bv_tv) < 0.005
    assert abs(vol.data.mean() - TARGETS.bv_tv) < 1e-4  # levels are order statistics
    # the fit runs on the block itself, so the lengths are met closely
    assert m.tb_th_mm == pytest.approx(TARGETS.tb_th_mm, rel=0.05)
    assert m.tb_sp_mm == pytest.approx(TARGETS.tb_sp_mm, rel=0.05)
    assert seed0.trials and all("tb_th_mm" in t for t in seed0.trials)
    assert {"wavelength_mm", "shape", "lower_level", "upper_level"} <= set(seed0.knobs)


def test_block_size_is_x_y_z():
    r = generate(TARGETS, size_mm=(2.4, 2.8, 3.2), voxel_size_mm=VOXEL, seed=3)
    assert r.volume.shape == (80, 70, 60)  # z, y, x
    assert abs(r.volume.data.mean() - TARGETS.bv_tv) < 0.005


def _mean_run_length(mask: np.ndarray, axis: int) -> float:
    """Mean length (voxels) of the bone intercepts along one axis (periodic)."""
    starts = np.count_nonzero(mask & ~np.roll(mask, 1, axis=axis))
    return mask.sum() / max(starts, 1)


def test_anisotropy_elongates_along_z():
    t = BoneTargets(bv_tv=0.25, tb_th_mm=0.16, tb_sp_mm=0.36, anisotropy=2.0)
    r = generate(t, size_mm=SIZE, voxel_size_mm=VOXEL, seed=0)
    m = r.volume.data
    lz, lx, ly = (_mean_run_length(m, a) for a in (0, 2, 1))
    # Stretching every correlation length along z by 2 should lengthen the mean bone
    # intercept along z by about 2 relative to x and y: seeds 0-2 give 1.96-2.03. The
    # block holds only ~4 correlation lengths along z, so allow sampling scatter and ask
    # for 1.6, still far from isotropic bone, whose z/x ratio is 1 +- 0.03 (seeds 0-2).
    assert lz / lx > 1.6 and lz / ly > 1.6
    iso = generate(TARGETS, size_mm=SIZE, voxel_size_mm=VOXEL, seed=0).volume.data
    assert 0.9 < _mean_run_length(iso, 0) / _mean_run_length(iso, 2) < 1.1


@pytest.mark.parametrize("kw", [
    dict(bv_tv=0.01, tb_th_mm=0.2, tb_sp_mm=0.4),
    dict(bv_tv=0.65, tb_th_mm=0.2, tb_sp_mm=0.4),
    dict(bv_tv=18.0, tb_th_mm=0.2, tb_sp_mm=0.4),
    dict(bv_tv=0.2, tb_th_mm=0.0, tb_sp_mm=0.4),
    dict(bv_tv=0.2, tb_th_mm=0.2, tb_sp_mm=-0.4),
    dict(bv_tv=0.2, tb_th_mm=float("nan"), tb_sp_mm=0.4),
    dict(bv_tv=0.2, tb_th_mm=0.2, tb_sp_mm=0.4, anisotropy=0.0),
    dict(bv_tv=0.05, tb_th_mm=0.4, tb_sp_mm=0.2),  # far denser lengths than the volume fraction allows
])
def test_impossible_targets_raise(kw):
    with pytest.raises(InputError) as exc:
        BoneTargets(**kw)
    assert exc.value.fix


def test_impossible_geometry_raises():
    with pytest.raises(InputError, match="too small") as exc:
        generate(TARGETS, size_mm=(1.0, 3.0, 3.0), voxel_size_mm=VOXEL)  # < 3 cells along x
    assert "--size" in exc.value.fix
    with pytest.raises(InputError, match="voxels"):
        generate(TARGETS, size_mm=SIZE, voxel_size_mm=0.1)  # Tb.Th under 2 voxels
    with pytest.raises(InputError):
        generate(TARGETS, size_mm=(3.0, 3.0), voxel_size_mm=VOXEL)
    with pytest.raises(InputError):
        generate(TARGETS, size_mm=SIZE, voxel_size_mm=-0.04)


def test_tb_n_follows():
    assert TARGETS.tb_n_per_mm == pytest.approx(0.25 / 0.16)


def test_progress_callback_reaches_the_end():
    calls = []
    generate(TARGETS, size_mm=SIZE, voxel_size_mm=VOXEL, seed=0, progress=lambda d, n: calls.append((d, n)))
    assert calls and calls[-1][0] == calls[-1][1]
    assert all(0 <= d <= n for d, n in calls)


def test_targets_from_specimens_csv_row_4():
    path = SHARED / "data" / "specimens.csv"
    if not path.is_file():
        pytest.skip("../shared/data/specimens.csv is not beside the checkout")
    t = targets_from_specimens_csv(path, 4)
    assert t.bv_tv == pytest.approx(0.2663)
    assert t.tb_th_mm == pytest.approx(0.24)
    assert t.tb_sp_mm == pytest.approx(0.40)
    assert t.anisotropy == 1.0
    assert t.tb_n_per_mm == pytest.approx(1.11, abs=0.02)  # the table's 1.10
    with pytest.raises(InputError, match="no specimen 9"):
        targets_from_specimens_csv(path, 9)


def test_targets_from_csv_errors(tmp_path):
    with pytest.raises(InputError):
        targets_from_specimens_csv(tmp_path / "missing.csv", 1)
    p = tmp_path / "t.csv"
    p.write_text("# comment\nspecimen,tip,bv_tv_percent,tb_sp_mm,tb_n_per_mm,tb_th_mm,role\n"
                 "1,flat,20.0,0.5,0.9,0.2,calibration\n")
    t = targets_from_specimens_csv(p, 1)
    assert (t.bv_tv, t.tb_th_mm, t.tb_sp_mm) == pytest.approx((0.2, 0.2, 0.5))
    with pytest.raises(InputError, match="no specimen 2"):
        targets_from_specimens_csv(p, 2)

"""Segmentation, pooling, resin jacket, specimen file and VTP export."""

from __future__ import annotations

import numpy as np
import pytest

from bonesph.errors import InputError
from bonesph.io.specimen_file import load_specimen, save_specimen
from bonesph.io.volume import Volume
from bonesph.io.vtk import read_vtp
from bonesph.specimen.build import PoolingOptions, specimen_from_volume
from bonesph.specimen.model import BONE, RESIN
from bonesph.specimen.particles import specimen_from_grid
from bonesph.specimen.pooling import pool_groups
from bonesph.specimen.segmentation import (Segmentation, crop, otsu_threshold, resolve_segmentation,
                                           segment, window_mask)


def _grey(shape=(16, 12, 8), seed=0):
    rng = np.random.default_rng(seed)
    return rng.integers(0, 256, size=shape, dtype=np.uint8)


def test_window_is_inclusive():
    data = np.array([[[74, 75, 200, 255]]], dtype=np.uint8).repeat(2, 0).repeat(2, 1)
    m = window_mask(data, Segmentation(lo=75, hi=255))
    assert m[0, 0].tolist() == [False, True, True, True]


def test_otsu_splits_a_bimodal_histogram_between_its_modes():
    rng = np.random.default_rng(1)
    data = np.concatenate([rng.normal(40, 5, 5000), rng.normal(180, 5, 3000)]).clip(0, 255).astype(np.uint8)
    t = otsu_threshold(data)
    # With well-separated modes Otsu's threshold lies between them (40 + 3 sd, 180 - 3 sd).
    assert 55 < t < 165


def test_pooling_rule_matches_a_direct_count():
    # Reference: fraction of each n^3 block counted by explicit loops.
    rng = np.random.default_rng(2)
    mask = rng.random((17, 13, 11)) < 0.4
    n = 4
    grid = pool_groups(mask, (0.01, 0.01, 0.01), n)
    gz, gy, gx = 17 // n, 13 // n, 11 // n
    assert grid.fraction.shape == (gz, gy, gx)
    for k in range(gz):
        for j in range(gy):
            for i in range(gx):
                block = mask[k * n:(k + 1) * n, j * n:(j + 1) * n, i * n:(i + 1) * n]
                assert grid.fraction[k, j, i] == pytest.approx(block.mean())
    assert grid.spacing_mm == pytest.approx((0.04, 0.04, 0.04))


def test_pooling_with_slab_segmentation_equals_segment_then_pool():
    grey = _grey((24, 16, 16))
    seg = Segmentation(lo=75, hi=255)
    a = pool_groups(grey, (0.02,) * 3, 8, to_mask=lambda s: window_mask(s, seg)).fraction
    b = pool_groups(window_mask(grey, seg), (0.02,) * 3, 8).fraction
    np.testing.assert_array_equal(a, b)


def test_particles_sit_at_group_centres_with_group_volume():
    mask = np.zeros((8, 8, 8), bool)
    mask[:4, :4, 4:] = True  # group (k=0, j=0, i=1) full, the rest empty
    grid = pool_groups(mask, (0.01, 0.01, 0.01), 4)
    spec = specimen_from_grid(grid, fill_fraction=0.5)
    assert spec.particle_count == 1
    np.testing.assert_allclose(spec.positions[0], [0.06, 0.02, 0.02])  # (i + 0.5) h, h = 0.04
    assert spec.volumes[0] == pytest.approx(0.04**3)


def test_fill_fraction_is_strictly_greater():
    mask = np.zeros((2, 2, 4), bool)
    mask[:, :, :2] = True
    mask[0, 0, 2:] = [True, False]  # second group: 1 of 8 voxels
    grid = pool_groups(mask, (1.0,) * 3, 2)
    assert grid.fraction.ravel().tolist() == [1.0, 0.125]
    half = np.zeros((2, 2, 2), bool)
    half[0] = True  # exactly 0.5: not more than 0.5, so no particle
    with pytest.raises(InputError, match="no pooling group"):
        specimen_from_grid(pool_groups(half, (1.0,) * 3, 2), fill_fraction=0.5)


def test_resin_jacket_counts_and_placement():
    mask = np.ones((6, 5, 4), bool)  # gz, gy, gx = 6, 5, 4 with n = 1
    grid = pool_groups(mask, (0.1, 0.1, 0.1), 1)
    spec = specimen_from_grid(grid, resin_mm=0.2)  # 2 layers
    n_side = (4 + 4) * (5 + 4) * 6 - 4 * 5 * 6
    assert spec.counts_per_material() == {"bone": 120, "resin": n_side}
    resin = spec.positions[spec.material_ids == RESIN]
    bone = spec.positions[spec.material_ids == BONE]
    assert resin[:, 0].min() == pytest.approx(-0.15) and resin[:, 0].max() == pytest.approx(0.55)
    assert resin[:, 2].min() >= bone[:, 2].min() and resin[:, 2].max() <= bone[:, 2].max()
    spec_b = specimen_from_grid(grid, resin_mm=0.2, resin_bottom=True)
    assert spec_b.counts_per_material()["resin"] == n_side + 8 * 9 * 2
    # No two particles on the same lattice site.
    assert len({tuple(r) for r in spec_b.lattice_index}) == spec_b.particle_count


def test_resin_errors():
    grid = pool_groups(np.ones((4, 4, 4), bool), (0.1,) * 3, 2)
    with pytest.raises(InputError, match="negative"):
        specimen_from_grid(grid, resin_mm=-1)
    with pytest.raises(InputError, match="thinner than half"):
        specimen_from_grid(grid, resin_mm=0.05)


def test_block_smaller_than_a_group_is_an_error():
    with pytest.raises(InputError, match="smaller than one pooling group"):
        pool_groups(np.ones((4, 10, 10), bool), (0.01,) * 3, 8)


def test_window_outside_data_range_and_missing_segmentation():
    vol = Volume(data=np.full((4, 4, 4), 10, np.uint8) + np.arange(4, dtype=np.uint8), spacing_mm=(0.1,) * 3,
                 source="v")
    with pytest.raises(InputError, match="outside the data range"):
        resolve_segmentation(vol, window=(100, 255))
    with pytest.raises(InputError, match="need a segmentation"):
        resolve_segmentation(vol)
    with pytest.raises(InputError, match="no bone"):
        segment(vol, Segmentation(lo=200, hi=255))


def test_two_level_data_are_taken_as_segmented():
    data = np.zeros((4, 4, 4), np.uint8)
    data[1] = 255
    seg = resolve_segmentation(Volume(data=data, spacing_mm=(0.1,) * 3))
    assert window_mask(data, seg).sum() == 16


def test_crop_is_a_view_with_shifted_origin():
    vol = Volume(data=_grey((10, 10, 10)), spacing_mm=(0.1, 0.2, 0.3))
    c = crop(vol, (1, 2, 3, 5, 6, 7))
    assert c.shape == (4, 4, 4) and c.origin_mm == pytest.approx((0.3, 0.4, 0.3))
    with pytest.raises(InputError, match="does not fit"):
        crop(vol, (0, 0, 0, 11, 5, 5))


def test_specimen_file_round_trip_and_vtp(tmp_path):
    vol = Volume(data=_grey((16, 16, 16)), spacing_mm=(0.02,) * 3, source="test")
    spec = specimen_from_volume(vol, Segmentation(lo=75, hi=255), PoolingOptions(group=4, resin_mm=0.08),
                                provenance={"command": "pytest"})
    path = save_specimen(tmp_path / "s.h5", spec)
    back = load_specimen(path)
    np.testing.assert_array_equal(back.positions, spec.positions)
    np.testing.assert_array_equal(back.material_ids, spec.material_ids)
    assert back.provenance["command"] == "pytest"
    assert back.provenance["segmentation"] == {"method": "window", "lo": 75.0, "hi": 255.0}
    assert back.summary()["particles_per_material"] == spec.counts_per_material()
    from bonesph.io.specimen_vtk import export_specimen_vtp

    export_specimen_vtp(tmp_path / "s.vtp", spec)
    pts, data = read_vtp(tmp_path / "s.vtp")
    np.testing.assert_allclose(pts, spec.positions)
    np.testing.assert_array_equal(data["material_id"], spec.material_ids)
    assert not list(tmp_path.glob(".*"))  # no temporary files left


def test_load_rejects_foreign_files(tmp_path):
    import h5py

    with h5py.File(tmp_path / "x.h5", "w") as f:
        f["a"] = 1
    with pytest.raises(InputError, match="not a bonesph specimen"):
        load_specimen(tmp_path / "x.h5")
    (tmp_path / "y.h5").write_text("hello")
    with pytest.raises(InputError, match="not a readable"):
        load_specimen(tmp_path / "y.h5")
    with pytest.raises(InputError, match="does not exist"):
        load_specimen(tmp_path / "z.h5")

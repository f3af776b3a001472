"""Tb.Th and Tb.Sp slab by slab (thickness.mean_local_thickness): the same numbers as the
whole-volume local thickness, for the study's full scans whose maps do not fit in memory."""

from __future__ import annotations

import numpy as np
import pytest


@pytest.fixture(scope="module")
def block():
    from bonesph.specimen.synthetic import BoneTargets, generate

    res = generate(BoneTargets(bv_tv=0.2, tb_th_mm=0.2, tb_sp_mm=0.6), size_mm=(2.5, 2.5, 3.0),
                   voxel_size_mm=0.03, seed=1)
    return np.asarray(res.volume.data, dtype=bool), (0.03, 0.03, 0.03)


@pytest.mark.parametrize("invert", [False, True])
@pytest.mark.parametrize("slab,margin", [(7, 2), (16, 4), (1000, 16)])
def test_slabs_give_the_whole_volume_mean(block, invert, slab, margin):
    """Any slab size and first margin (the margin grows until every distance the slab
    reads is exact): the mean equals the whole map's to float64 summation order (1e-12);
    the marrow (invert) needs margins past Tb.Sp / 2 = 10 voxels, so (7, 2) exercises the
    growth."""
    from bonesph.morphometry.thickness import local_thickness, mean_local_thickness

    mask, sp = block
    m = ~mask if invert else mask
    ref = float(local_thickness(m, sp)[m].mean(dtype=np.float64))
    calls = []
    got = mean_local_thickness(mask, sp, invert=invert, slab=slab, margin=margin,
                               progress=lambda d, t: calls.append((d, t)))
    assert got == pytest.approx(ref, rel=1e-12)
    assert calls[-1][0] == calls[-1][1]  # the progress reaches its total


def test_measure_switches_to_slabs_above_the_limit_with_the_same_numbers(block, monkeypatch):
    from bonesph.morphometry import metrics

    mask, sp = block
    whole = metrics.measure(mask, sp)
    monkeypatch.setattr(metrics, "SLAB_VOXELS", 1000)
    slabs = metrics.measure(mask, sp)
    assert slabs.tb_th_mm == pytest.approx(whole.tb_th_mm, rel=1e-12)
    assert slabs.tb_sp_mm == pytest.approx(whole.tb_sp_mm, rel=1e-12)
    assert slabs.bv_tv == whole.bv_tv

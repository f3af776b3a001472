"""Local thickness on cubic voxels in lattice arithmetic (thickness.py, _kernels.py): the
squared distance transform against scipy's, the discrete containment table against brute
force, and the ridge it gives against the continuous one. The maps themselves are checked
against the brute-force oracle in test_morphometry_phantoms.py."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.ndimage import distance_transform_edt, gaussian_filter


def _phantom(shape, sigma, level, seed):
    """Struts and pores of a smoothed random field, cut at ``level`` standard deviations."""
    rng = np.random.default_rng(seed)
    f = gaussian_filter(rng.standard_normal(shape), sigma)
    return f > level * f.std()


@pytest.mark.parametrize("seed", range(12))
def test_squared_distance_transform_is_scipys_exactly(seed):
    """Integers, so exact: rint(d_scipy^2) == edt_squared, on shapes down to one voxel
    thick and structures with rows, columns and planes that hold no outside voxel."""
    from bonesph.morphometry._kernels import edt_squared

    rng = np.random.default_rng(100 + seed)
    shape = tuple(int(v) for v in rng.integers(1, 30, 3))
    m = _phantom(shape, rng.uniform(0.5, 3.0), rng.uniform(-1.5, 0.3), seed)
    if m.all():
        m.flat[rng.integers(m.size)] = False
    ref = np.rint(distance_transform_edt(m) ** 2).astype(np.int64)
    np.testing.assert_array_equal(edt_squared(m).astype(np.int64), ref)


def test_squared_distance_transform_of_one_outside_voxel():
    from bonesph.morphometry._kernels import edt_squared

    m = np.ones((7, 9, 11), bool)
    m[2, 3, 4] = False
    k, j, i = np.indices(m.shape)
    np.testing.assert_array_equal(edt_squared(m), (k - 2) ** 2 + (j - 3) ** 2 + (i - 4) ** 2)


def test_containment_table_is_the_brute_force_containment():
    """Q_min(P, e) is the smallest Q for which the lattice ball {|v|^2 < P} shifted by e
    lies in {|w|^2 < Q}: checked by enumerating the balls for P < 120 and every offset
    class of reach 2, at Q_min (contained) and Q_min - 1 (not)."""
    from bonesph.morphometry.thickness import containment_table

    qmin, offset_class, m2 = containment_table(2, 256)
    r = 12
    g = np.arange(-r, r + 1)
    vz, vy, vx = (a.ravel() for a in np.meshgrid(g, g, g, indexing="ij"))
    n2 = vz ** 2 + vy ** 2 + vx ** 2
    for (a, b, c) in [(1, 0, 0), (1, 1, 0), (1, 1, 1), (2, 0, 0), (2, 1, 0), (2, 1, 1), (2, 2, 0), (2, 2, 2)]:
        cls = offset_class[a, b, c]
        assert m2[cls] == a * a + b * b + c * c
        for p in range(1, 120):
            ball = n2 < p
            far = ((vz[ball] - a) ** 2 + (vy[ball] - b) ** 2 + (vx[ball] - c) ** 2).max()
            assert qmin[cls, p] == far + 1  # far < Q_min: inside; far >= Q_min - 1: not
    # every permutation and sign of an offset has the class of its sorted magnitudes
    assert offset_class[0, 1, 2] == offset_class[2, 1, 0] == offset_class[1, 0, 2]


def test_lattice_ridge_is_inside_the_continuous_ridge_and_much_smaller():
    """A sphere the continuous test removes (d(q) >= d(p) + |p - q|) is removed by the
    discrete one too; on a trabecular-like phantom the discrete ridge keeps a minority of
    the voxels (measured 0.16-0.20 on bone and marrow at 0.017 mm) where the continuous
    one keeps nearly all."""
    from bonesph.morphometry._kernels import ridge_flags
    from bonesph.morphometry.thickness import _distances, _edt, _ridge_flags

    s = 0.02
    for m in (_phantom((40, 44, 48), 3.0, 0.1, 1), ~_phantom((40, 44, 48), 3.0, 0.1, 1)):
        lattice = _ridge_flags(_distances(m, (s, s, s)), (s, s, s))
        continuous = ridge_flags(_edt(m, (s, s, s)), s, s, s, 0, m.shape[0])
        assert not np.any(lattice & ~continuous)
        assert lattice.sum() < 0.35 * m.sum() < continuous.sum()


def test_lattice_maps_beyond_the_table_use_the_continuous_bound(monkeypatch):
    """Past the table the ridge test falls back to P + m + ceil(2 sqrt((P - 1) m)): exact,
    so a tiny table gives the same map (only a larger ridge)."""
    from bonesph.morphometry import thickness

    m = _phantom((30, 32, 34), 3.0, -0.2, 2)
    sp = (0.03, 0.03, 0.03)
    ref = thickness.local_thickness(m, sp)
    monkeypatch.setattr(thickness, "TABLE_P2", 5)
    small = thickness.local_thickness(m, sp)
    np.testing.assert_array_equal(small, ref)
    np.testing.assert_array_equal(ref, thickness.local_thickness_reference(m, sp))


def test_a_structure_with_no_outside_voxel_is_refused():
    from bonesph.errors import InputError
    from bonesph.morphometry.thickness import local_thickness, mean_local_thickness

    m = np.ones((8, 8, 8), bool)
    with pytest.raises(InputError, match="no voxel outside"):
        local_thickness(m, (0.02,) * 3)
    with pytest.raises(InputError, match="no voxel outside"):
        mean_local_thickness(~m, (0.02,) * 3, invert=True)


def test_measure_reports_progress_through_the_architecture():
    from bonesph.morphometry.metrics import measure

    m = _phantom((24, 24, 24), 2.0, 0.2, 3)
    calls = []
    measure(m, (0.02, 0.02, 0.02), architecture=True, progress=lambda d, t: calls.append((d, t)))
    done = [d for d, _ in calls]
    assert done == sorted(done) and calls[-1][0] == calls[-1][1] and len(calls) >= 5

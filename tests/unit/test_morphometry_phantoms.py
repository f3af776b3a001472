"""Morphometry on phantoms whose answer is known exactly.

Tolerance: one voxel. The discretisation (bonesph.morphometry.thickness) paints
tau = 2 d(p), d the centre-to-centre distance to the nearest outside voxel, so a plate of
T voxels measures T (even T) or T + 1 (odd T); a voxel-centred digital rod or ball of
diameter D measures within one voxel of D.
"""

from __future__ import annotations

import numpy as np
import pytest

from bonesph.errors import InputError
from bonesph.morphometry import local_thickness, measure
from bonesph.morphometry.thickness import local_thickness_reference

S = 0.02  # voxel size [mm]


@pytest.mark.parametrize("t_vox", [3, 4, 5, 8, 11])
def test_plate_thickness_within_one_voxel(t_vox):
    v = np.zeros((40, 24, 26), bool)
    v[10:10 + t_vox] = True
    th = local_thickness(v, (S, S, S))
    assert abs(th[v].mean() - t_vox * S) <= S + 1e-6
    assert np.all(th[~v] == 0)


@pytest.mark.parametrize("d_vox", [5, 8, 12])
def test_rod_diameter_within_one_voxel(d_vox):
    n = 48
    z, y, x = np.indices((n, n, n))
    c = n // 2  # axis through voxel centres: the digital rod is symmetric
    rod = (y - c) ** 2 + (x - c) ** 2 <= (d_vox / 2) ** 2
    th = local_thickness(rod, (S, S, S))
    # The maximal inscribed sphere of a cylinder is its own diameter everywhere.
    assert abs(th[rod].mean() - d_vox * S) <= S + 1e-6


def test_sphere_lattice_thickness_and_separation():
    # Balls of diameter D on a cubic lattice of pitch P (voxels): Tb.Th = D within one
    # voxel; BV/TV = (pi/6) D^3 / P^3 up to the digitisation of the balls (a few %).
    D, P, reps = 10, 16, 4
    n = P * reps
    z, y, x = (np.indices((n, n, n)) % P) - P // 2  # ball centres on voxel centres
    balls = x**2 + y**2 + z**2 <= (D / 2) ** 2
    m = measure(balls, (S, S, S))
    assert abs(m.tb_th_mm - D * S) <= S + 1e-6
    assert abs(m.bv_tv - np.pi / 6 * D**3 / P**3) / (np.pi / 6 * D**3 / P**3) < 0.05
    # Tb.N is defined as BV/TV / Tb.Th.
    assert m.tb_n_per_mm == pytest.approx(m.bv_tv / m.tb_th_mm)


def test_parallel_plates_separation():
    # Plates of T voxels with gaps of G voxels: Tb.Sp is the gap, within one voxel.
    # One period = plate + gap, with half a gap at each end of the array: the volume's
    # faces are not taken as marrow boundaries, so the end half-gaps measure G too.
    T, G = 5, 12
    v = np.zeros((4 * (T + G), 20, 20), bool)
    for k in range(4):
        v[G // 2 + k * (T + G):G // 2 + k * (T + G) + T] = True
    m = measure(v, (S, S, S))
    assert abs(m.tb_th_mm - T * S) <= S + 1e-6
    assert abs(m.tb_sp_mm - G * S) <= S + 1e-6


def test_off_grid_rods_within_digitisation_error():
    # Rods whose axis is off the voxel grid are not exact phantoms: digitising a disk of
    # diameter D moves its width by up to one voxel, and the sphere fit adds up to one more
    # on top (measured worst case 1.13 voxels over these offsets). Tolerance 1.5 voxels.
    rng = np.random.default_rng(7)
    n = 40
    z, y, x = np.indices((n, n, n)).astype(float)
    for d_vox in (6, 9, 13):
        oy, ox = rng.uniform(0, 1, 2)
        rod = (y - 20 - oy) ** 2 + (x - 20 - ox) ** 2 <= (d_vox / 2) ** 2
        th = local_thickness(rod, (S, S, S))
        assert abs(th[rod].mean() - d_vox * S) <= 1.5 * S


def test_anisotropic_spacing_plate():
    # A plate normal to z of 6 slices at dz = 0.03 mm with dx = dy = 0.01 mm: 0.18 mm thick;
    # one voxel of tolerance is the coarsest spacing.
    v = np.zeros((30, 30, 30), bool)
    v[10:16] = True
    th = local_thickness(v, (0.03, 0.01, 0.01))
    assert abs(th[v].mean() - 0.18) <= 0.03 + 1e-6


def test_compiled_matches_numpy_reference():
    from scipy.ndimage import gaussian_filter

    rng = np.random.default_rng(3)
    m = gaussian_filter(rng.standard_normal((18, 20, 22)), 2) > 0.05
    for sp in [(S, S, S), (0.01, 0.012, 0.011)]:
        np.testing.assert_array_equal(local_thickness(m, sp), local_thickness_reference(m, sp))


def test_empty_and_full_segmentations_are_errors():
    with pytest.raises(InputError, match="no bone"):
        measure(np.zeros((8, 8, 8), bool), (S, S, S))
    with pytest.raises(InputError, match="all bone"):
        measure(np.ones((8, 8, 8), bool), (S, S, S))


def test_shrew_roi(shared_data):
    """The real trabecular ROI: BV/TV by voxel count is 0.2935 (shared/data/README.md)."""
    import SimpleITK as sitk

    img = sitk.ReadImage(str(shared_data / "shrew" / "Shrew.nrrd"))
    a = sitk.GetArrayFromImage(img) > 0
    sp = tuple(reversed(img.GetSpacing()))
    m = measure(a, sp)
    assert m.bv_tv == pytest.approx(0.2935, abs=5e-5)
    # Plausible ranges for a shrew's trabeculae at 4.1 um (tens of micrometres).
    assert 0.01 < m.tb_th_mm < 0.1 and 0.01 < m.tb_sp_mm < 0.2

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


# --------------------------------------------------------------------------------------
# Fabric (MIL), connectivity (Euler characteristic) and SMI: bonesph.morphometry.fabric,
# .connectivity, .smi. Phantoms of 48-60 voxels a side; every tolerance says where it
# comes from.
# --------------------------------------------------------------------------------------

EZ = np.array([0.0, 0.0, 1.0])  # the z axis in the (x, y, z) components the fabric reports


def _grid(n):
    return np.indices((n, n, n)).astype(float)  # z, y, x voxel indices


def _ball_lattice(n, pitch, radius):
    # voxel-centred balls: each digital ball has the cube's symmetry, so its MIL ellipsoid
    # (the quadratic part of a cubic-symmetric function of the direction) is a sphere
    z, y, x = (_grid(n) + 0.5) % pitch - pitch / 2
    return x**2 + y**2 + z**2 <= radius**2


def test_fabric_parallel_plates():
    # Plates normal to z, 5 voxels thick every 15: lines of direction n cross 2 |n_z| / P
    # interfaces per mm, so 1/MIL^2 = n^T diag(0, 0, (2/P)^2) n exactly: DA = 1,
    # eigenvalues (0, 0, 1), the largest (the shortest MIL) along the plate normal z.
    # Tolerance 0.005 on DA and the eigenvalues: the sampling noise, measured 0.001-0.003
    # over five seeds (lines nearly parallel to the plates make lambda_min a little < 0).
    from bonesph.morphometry.fabric import measure_fabric

    z, _, _ = _grid(60)
    f = measure_fabric((z - 5) % 15 < 5, (S, S, S))
    assert abs(f.da - 1.0) < 0.005
    np.testing.assert_allclose(f.eigenvalues, [0, 0, 1], atol=0.005)
    assert abs(f.eigenvectors[2] @ EZ) > 0.9999
    # The scale: (2 / P)^2, P = 15 voxels = 0.3 mm. The plates start 5 voxels in, so a line
    # along z meets all 8 interfaces of its 4 periods (the volume's face is not one), on a
    # sampled span half a step short of 60 voxels on average: 1 % high; tolerance 2 %.
    assert f.tensor_per_mm2[2, 2] == pytest.approx((2 / (15 * S)) ** 2, rel=0.02)


def test_fabric_oblique_plates_and_anisotropic_voxels():
    # Plates with an oblique normal: DA = 1 again. The staircase of the digital plates is
    # what the interpolation of a half-voxel-smoothed mask removes (fabric.py: nearest-voxel
    # sampling gives 0.83 here); measured 0.992-0.993 over five seeds, tolerance 0.015.
    from bonesph.morphometry.fabric import measure_fabric

    z, y, x = _grid(48)
    normal_zyx = np.array([1.0, 0.5, 0.3]) / np.linalg.norm([1.0, 0.5, 0.3])
    plates = (z * normal_zyx[0] + y * normal_zyx[1] + x * normal_zyx[2]) % 12 < 4
    f = measure_fabric(plates, (S, S, S))
    assert f.da > 0.985
    assert abs(f.eigenvectors[2] @ normal_zyx[::-1]) > 0.999
    # Plates normal to z on voxels three times thicker along z: physical lines, same answer.
    f = measure_fabric(z % 12 < 4, (0.03, 0.01, 0.01))
    assert abs(f.da - 1.0) < 0.005 and abs(f.eigenvectors[2] @ EZ) > 0.9999


def test_fabric_rods_main_direction():
    # Rods along z (radius 3 voxels, pitch 12): a line crosses 2 R |n_perp| / pitch^2 rods
    # per unit length (Buffon), so 1/MIL^2 is proportional to 1 - n_z^2: eigenvalues
    # (0, 1/2, 1/2), DA = 1, the main direction (smallest eigenvalue, longest MIL) along z.
    # Tolerances from five seeds: DA 0.99-1.01, eigenvalues within 0.015.
    from bonesph.morphometry.fabric import measure_fabric

    _, y, x = _grid(48)
    rods = (y % 12 - 5.5) ** 2 + (x % 12 - 5.5) ** 2 <= 9
    f = measure_fabric(rods, (S, S, S))
    assert abs(f.da - 1.0) < 0.015
    np.testing.assert_allclose(f.eigenvalues, [0, 0.5, 0.5], atol=0.02)
    assert abs(f.eigenvectors[0] @ EZ) > 0.999


def test_fabric_isotropic_balls_and_known_spheroids():
    # Any arrangement of equal balls is crossed 2 N_V pi R^2 times per unit length in every
    # direction: DA = 0. Measured 0.0065-0.013 over six seeds (sampling noise, 48^3):
    # tolerance 0.025.
    from bonesph.morphometry.fabric import measure_fabric

    f = measure_fabric(_ball_lattice(48, 12, 4), (S, S, S))
    assert f.da < 0.025
    np.testing.assert_allclose(f.eigenvalues, [1 / 3] * 3, atol=0.01)
    # Spheroids x = A u (|u| <= 1), A = diag(5, 5, 7.5) voxels: the projected area is
    # pi |det A| |A^-1 n|, so 1/MIL^2 is proportional to n^T A^-2 n and
    # DA = 1 - (5 / 7.5)^2 = 0.5556, normalised eigenvalues (0.1818, 0.4091, 0.4091), the
    # main direction along the long axis z. Measured DA 0.562-0.563 over four seeds (the
    # digital spheroid is 1 % more anisotropic): tolerance 0.015.
    z, y, x = _grid(60)
    spheroids = (((x + 0.5) % 15 - 7.5) / 5) ** 2 + (((y + 0.5) % 15 - 7.5) / 5) ** 2 \
        + (((z + 0.5) % 20 - 10) / 7.5) ** 2 <= 1
    f = measure_fabric(spheroids, (S, S, S))
    assert f.da == pytest.approx(1 - (5 / 7.5) ** 2, abs=0.015)
    np.testing.assert_allclose(f.eigenvalues, np.array([1 / 7.5**2, 1 / 25, 1 / 25]) / (1 / 7.5**2 + 2 / 25),
                               atol=0.01)
    assert abs(f.eigenvectors[0] @ EZ) > 0.999


def test_mil_kernel_matches_numpy_reference():
    from bonesph.morphometry.fabric import mil_counts, mil_counts_reference, mil_directions, smoothed_mask

    rng = np.random.default_rng(4)
    sp = (0.02, 0.025, 0.03)
    field = smoothed_mask(rng.random((12, 13, 14)) < 0.4, sp)
    dirs = mil_directions(9, seed=2)
    length, count = mil_counts(field, sp, dirs, grid=8, seed=1)
    ref_length, ref_count = mil_counts_reference(field, sp, dirs, grid=8, seed=1)
    np.testing.assert_array_equal(count, ref_count)
    np.testing.assert_allclose(length, ref_length, rtol=1e-12)
    assert count.min() > 0


def _rod_lattice(nodes, pitch, width, margin):
    """nodes^3 nodes joined by square rods (width voxels) along x, y, z; rods end at the
    outermost nodes; ``margin`` voxels of marrow all round."""
    n = 2 * margin + (nodes - 1) * pitch + width
    m = np.zeros((n, n, n), bool)
    lo, hi = margin, margin + (nodes - 1) * pitch + width
    for a in range(margin, hi, pitch):
        for b in range(margin, hi, pitch):
            m[a:a + width, b:b + width, lo:hi] = True
            m[a:a + width, lo:hi, b:b + width] = True
            m[lo:hi, a:a + width, b:b + width] = True
    return m


def _brute_force_euler(m):
    """V - E + F - C from the sets of distinct cells of the closed voxels (oracle)."""
    import itertools

    verts, edges, faces = set(), set(), set()
    for k, j, i in np.argwhere(m):
        p = (k, j, i)
        for d in itertools.product((0, 1), repeat=3):
            verts.add((k + d[0], j + d[1], i + d[2]))
        for ax in range(3):
            others = [a for a in range(3) if a != ax]
            for d in itertools.product((0, 1), repeat=2):
                q = list(p)
                q[others[0]] += d[0]
                q[others[1]] += d[1]
                edges.add((ax, *q))
            for d in (0, 1):
                q = list(p)
                q[ax] += d
                faces.add((ax, *q))
    return len(verts) - len(edges) + len(faces) - int(m.sum())


def test_euler_characteristic_against_cell_sets_and_labels():
    from scipy.ndimage import label

    from bonesph.morphometry.connectivity import euler_characteristic, euler_characteristic_2d

    rng = np.random.default_rng(11)
    for _ in range(10):
        m = rng.random((5, 6, 7)) < rng.uniform(0.2, 0.8)
        assert euler_characteristic(m) == _brute_force_euler(m)
    # two voxels sharing only a corner are one 26-connected piece; a hollow cube (a sphere
    # shell) has chi = 2; a digital ring (a torus) 0
    corner = np.zeros((4, 4, 4), bool)
    corner[1, 1, 1] = corner[2, 2, 2] = True
    shell = np.zeros((7, 7, 7), bool)
    shell[1:6, 1:6, 1:6] = True
    shell[2:5, 2:5, 2:5] = False
    ring = np.zeros((3, 7, 7), bool)
    ring[1, 1:6, 1:6] = True
    ring[1, 2:5, 2:5] = False
    assert [euler_characteristic(a) for a in (corner, shell, ring)] == [1, 2, 0]
    # 2-D, 8-connected: sparse random pixels rarely enclose a hole, so chi = components
    img = rng.random((40, 40)) < 0.15
    assert euler_characteristic_2d(img) == label(img, structure=np.ones((3, 3)))[1] - \
        (label(~np.pad(img, 1))[1] - 1)


@pytest.mark.parametrize("nodes", [2, 3, 4])
def test_rod_lattice_euler_characteristic_exact(nodes):
    # A graph of V = N^3 nodes and E = 3 N^2 (N - 1) rods, thickened: chi = V - E, and the
    # independent loops are beta1 = E - V + 1 = 1 - chi. Clear of the volume's faces, the
    # edge correction is 0 and Conn.D = beta1 / tile volume. Exact: integers.
    from bonesph.morphometry.connectivity import euler_characteristic, measure_connectivity

    m = _rod_lattice(nodes, pitch=9, width=3, margin=2)
    chi = nodes**3 - 3 * nodes**2 * (nodes - 1)
    assert euler_characteristic(m) == chi
    c = measure_connectivity(m, (S, S, S))
    assert c.euler_contribution == chi
    assert c.connectivity == 3 * nodes**2 * (nodes - 1) - nodes**3 + 1
    assert c.conn_d_per_mm3 == pytest.approx(c.connectivity / ((m.shape[0] - 1) * S) ** 3)


@pytest.mark.parametrize("cells,offset", [(1, 0), (2, 4), (3, 7)])
def test_periodic_lattice_edge_correction_exact(cells, offset):
    # An infinite cubic lattice of rods has chi = 1 node - 3 rods = -2 per cell. A volume of
    # cells x P + 1 voxels is one tile of it (neighbouring tiles share a voxel layer), so the
    # edge-corrected contribution is exactly -2 cells^3, wherever the cut falls; the
    # uncorrected chi of the cut volume is not.
    from bonesph.morphometry.connectivity import euler_characteristic, euler_contribution

    pitch, width = 10, 3
    on = (np.arange(cells * pitch + 1) - offset) % pitch < width
    z, y, x = np.meshgrid(on, on, on, indexing="ij")
    lattice = (y & x) | (z & x) | (z & y)
    assert euler_contribution(lattice) == -2 * cells**3
    assert euler_characteristic(lattice) != -2 * cells**3


def test_edge_correction_is_additive_on_random_periodic_bone():
    # A random periodic structure cut at k periods: the contributions add up exactly,
    # delta_chi(k^3 periods) = k^3 delta_chi(1 period).
    from bonesph.morphometry.connectivity import euler_contribution

    base = np.random.default_rng(2).random((8, 8, 8)) < 0.35

    def periods(k):
        return np.pad(np.tile(base, (k, k, k)), ((0, 1),) * 3, mode="wrap")

    one = euler_contribution(periods(1))
    assert one == euler_contribution(periods(2)) / 8 == euler_contribution(periods(3)) / 27
    # A ball centred on a face, an edge or a corner voxel is shared by 2, 4 or 8 tiles; a
    # plate or a rod through the volume is part of an infinite one and contributes 0.
    z, y, x = np.indices((30, 30, 30))
    for centre, share in (((15, 15, 15), 1), ((0, 15, 15), 1 / 2), ((0, 0, 15), 1 / 4), ((29, 0, 29), 1 / 8)):
        ball = (z - centre[0]) ** 2 + (y - centre[1]) ** 2 + (x - centre[2]) ** 2 <= 36
        assert euler_contribution(ball) == share
    assert euler_contribution(abs(z - 12) < 3) == 0
    assert euler_contribution((y - 15) ** 2 + (x - 15) ** 2 <= 25) == 0


def test_separated_balls_connectivity_and_smi():
    # 27 separate balls: chi = 27 (27 pieces, no loops, no cavities), none touches a face so
    # delta_chi = 27, connectivity = 1 - 27 and Conn.D < 0 (as the definition gives).
    # SMI of a ball is 4 whatever its radius; the smoothed voxel surface gives 3.94 for
    # radius 6 voxels (smi.py: the corrugation of the digital surface, -1.5 %) and 3.90 for
    # radius 4 off the grid: tolerance 0.15 (4 %).
    from bonesph.morphometry.connectivity import measure_connectivity
    from bonesph.morphometry.smi import structure_model_index

    balls = _ball_lattice(60, 20, 6)
    c = measure_connectivity(balls, (S, S, S))
    assert c.euler == 27 and c.euler_contribution == 27 and c.connectivity == -26
    assert c.conn_d_per_mm3 == pytest.approx(-26 / (59 * S) ** 3)
    assert structure_model_index(balls, (S, S, S)).smi == pytest.approx(4.0, abs=0.15)
    z, y, x = _grid(60)
    off_grid = ((z + 0.37) % 15 - 7.5) ** 2 + ((y + 0.26) % 15 - 7.5) ** 2 + ((x + 0.11) % 15 - 7.5) ** 2 <= 16
    assert structure_model_index(off_grid, (S, S, S)).smi == pytest.approx(4.0, abs=0.15)


def test_smi_rods_and_plates():
    # Rods (cylinders): SMI = 3 whatever the radius; measured 2.94 (radius 4 voxels) and
    # 2.90 (radius 2.5), the corrugation bias of smi.py: tolerance 0.15 (5 %). The rods run
    # through the volume's faces: the cut faces are not surface, so they add nothing.
    # Plates: flat, dS/dr = 0: exactly 0 when normal to an axis (the smoothed field varies
    # along z only), |SMI| < 0.02 oblique (measured 0.001-0.006).
    from bonesph.morphometry.smi import structure_model_index

    z, y, x = _grid(60)
    for radius, pitch in ((4, 15), (2.5, 12)):
        rods = ((y + 0.26) % pitch - pitch / 2) ** 2 + ((x + 0.11) % pitch - pitch / 2) ** 2 <= radius**2
        assert structure_model_index(rods, (S, S, S)).smi == pytest.approx(3.0, abs=0.15)
    assert abs(structure_model_index(z % 15 < 5, (S, S, S)).smi) < 1e-9
    normal = np.array([1.0, 0.5, 0.3]) / np.linalg.norm([1.0, 0.5, 0.3])
    oblique = (z * normal[0] + y * normal[1] + x * normal[2]) % 15 < 5
    assert abs(structure_model_index(oblique, (S, S, S)).smi) < 0.02


def test_isosurface_on_analytic_distance_fields():
    # Signed distance fields sampled at h = 0.1: the marching-tetrahedra surface is exact to
    # O(h^2 / R^2) (measured 0.3 % on the ball, 0.8 % on the torus): tolerance 1.5 %.
    # Ball R: V = 4/3 pi R^3, S = 4 pi R^2, dS/dr = 8 pi R, SMI = 4. Torus (R, r):
    # V = 2 pi^2 R r^2, S = 4 pi^2 R r, dS/dr = 4 pi^2 R (the tube's curvature 1/r; the
    # other principal curvature integrates to 0), SMI = 3.
    from bonesph.morphometry.smi import isosurface_measures

    h = 0.1
    z, y, x = (_grid(40) - 19.3) * h
    big, small = 1.2, 0.45
    cases = [(1.3 - np.sqrt(x**2 + y**2 + z**2), (4 / 3 * np.pi * 1.3**3, 4 * np.pi * 1.3**2, 8 * np.pi * 1.3)),
             (small - np.sqrt((np.sqrt(x**2 + y**2) - big) ** 2 + z**2),
              (2 * np.pi**2 * big * small**2, 4 * np.pi**2 * big * small, 4 * np.pi**2 * big))]
    for field, exact in cases:
        got = isosurface_measures(field, 0.0, (h, h, h))
        np.testing.assert_allclose(got, exact, rtol=0.015)
        assert 6 * got[0] * got[2] / got[1] ** 2 == pytest.approx(6 * exact[0] * exact[2] / exact[1] ** 2,
                                                                   rel=0.015)
    # dS/dr is the derivative of the area as the level moves outwards (|grad| = 1 here):
    # against a central difference of the area over the level, to 1 %.
    torus = cases[1][0]
    eps = 1e-3
    ds = (isosurface_measures(torus, -eps, (h, h, h))[1] - isosurface_measures(torus, eps, (h, h, h))[1]) / (2 * eps)
    assert isosurface_measures(torus, 0.0, (h, h, h))[2] == pytest.approx(ds, rel=0.01)


def test_isosurface_kernel_matches_numpy_reference():
    from scipy.ndimage import gaussian_filter

    from bonesph.morphometry.smi import isosurface_measures, isosurface_measures_reference

    rng = np.random.default_rng(6)
    field = gaussian_filter(rng.standard_normal((11, 12, 13)), 1.5)
    sp = (0.02, 0.025, 0.03)
    # same float32 field; the two take the gradient's differences in different precision
    # (float32 in the kernel, NumPy's gradient of a float32 array): 1e-6
    np.testing.assert_allclose(isosurface_measures(field, 0.02, sp),
                               isosurface_measures_reference(field.astype(np.float32), 0.02, sp), rtol=1e-6)


def test_measure_architecture_keys_and_cli_threshold(tmp_path):
    # The command's --threshold T segments bone = value >= T, and --json carries the new keys.
    import json

    import SimpleITK as sitk
    from typer.testing import CliRunner

    from bonesph.cli import app

    m = measure(np.zeros((8, 8, 8), bool) | (np.indices((8, 8, 8))[0] % 4 == 0), (S, S, S))
    assert "da" not in m.as_dict()  # the architecture is measured on request only
    data = np.full((24, 24, 24), 30, np.uint8)
    data[:, :, 2:5] = data[:, :, 12:15] = 200
    img = sitk.GetImageFromArray(data)
    img.SetSpacing((S, S, S))
    sitk.WriteImage(img, str(tmp_path / "plates.nrrd"))
    r = CliRunner().invoke(app, ["morphometry", str(tmp_path / "plates.nrrd"), "--threshold", "200", "--json"])
    assert r.exit_code == 0, r.output
    text = r.stdout  # the progress goes to stderr (mixed into stdout by click < 8.2: skip to the JSON)
    out = json.loads(text[text.index("{"):])
    assert out["bv_tv"] == pytest.approx(6 / 24)
    assert abs(out["da"] - 1) < 0.01 and abs(out["smi"]) < 1e-9
    assert abs(out["fabric_eigenvectors"][2][0]) > 0.999  # the plates' normal is x
    assert np.shape(out["fabric_eigenvectors"]) == (3, 3) and len(out["fabric_eigenvalues"]) == 3
    assert out["conn_d_per_mm3"] == pytest.approx(1 / (23 * S) ** 3)  # plates: delta_chi = 0
    r = CliRunner().invoke(app, ["morphometry", str(tmp_path / "plates.nrrd"), "--threshold", "200", "--otsu"])
    assert r.exit_code != 0

"""Synthetic trabecular bone made to order: target BV/TV, Tb.Th, Tb.Sp (and anisotropy).

Model: a level cut of a Gaussian random field.

1. White noise is filtered in Fourier space with a band-limited spectral density, a
   Gaussian shell around the wavenumber k0 = 2 pi / lambda,

       S(k) ~ exp(-(|k'| - k0)^2 / (2 (b k0)^2)),   |k'|^2 = kx^2 + ky^2 + (a kz)^2,

   with relative bandwidth b = :data:`BANDWIDTH` and anisotropy a: compressing the
   spectrum along kz by a stretches every correlation length along z by a, so the
   structure is elongated along z by that factor. The field f is computed with
   ``scipy.fft.rfftn``/``irfftn`` in float32.
2. Bone is where the field lies between two levels, u1 <= f < u2: the leveled-wave or
   two-cut model of Berk (1987, Phys Rev Lett 58:2718; 1991, Phys Rev A 44:5069), used for
   porous media by Roberts & Teubner (1995, Phys Rev E 51:4141). Both levels are order
   statistics of the generated field itself, so BV/TV is met to within one voxel.

Three knobs meet the three targets:

- the volume fraction sets the distance between the levels (exact, by quantiles);
- the wavelength lambda scales Tb.Th and Tb.Sp together (nearly in proportion);
- the *shape* knob s sets the ratio Tb.Th / Tb.Sp. For s in [0, 1] it is the position
  of the band: a fraction q = s^2 / 2 of the marrow volume lies below the lower level.
  s = 1 (q = 1/2, band symmetric about the median) gives thin curved sheets (plates);
  s = 0 (q = 0) is the one-level cut f < u2, compact rods and nodes; in between the
  lower level perforates the thickest nodes (small closed marrow cavities, a fraction q
  of the marrow). For s in [:data:`SHAPE_MIN`, 0) the one-level cut is applied to
  ``f/sd(f) + s (|grad f|^2 / mean|grad f|^2 - 1)`` instead: bone then prefers the flat
  parts of the field (around its minima), which rounds the nodes and thins the necks
  between them, raising Tb.Th at a given BV/TV. This extension is ours, not from the
  papers above. It costs connectivity: at BV/TV 0.19 the largest connected bone cluster
  holds ~87 % of the bone at s = 0, ~71 % at s = -0.1 and ~23 % at s = -0.2 (measured on
  4.4 mm cubes), so s stops at -0.1. Targets more compact than that (specimen 3 of the
  reference study: BV/TV 0.19 with Tb.Th/Tb.Sp 0.57, against ~0.52 reachable) get the
  closest block, with the error split evenly between Tb.Th and Tb.Sp (about 4 % each),
  ``knobs['ratio_reachable']`` False and a warning. The bone's largest-cluster share
  is reported in ``volume.metadata['largest_bone_cluster_fraction']``.

Fitting (:func:`generate`): the knobs are fitted on trial fields on a periodic sub-block
(a cube of about six trabecular cells, at most about 2 M voxels, same voxel size, same
white noise for every trial) measured with :func:`bonesph.morphometry.measure`, by a
Broyden (quasi-Newton) search on (log lambda, s) for the residuals
(log Tb.Th/target, log Tb.Sp/target), warm-started from a built-in fit of the model's
behaviour. When the whole block is no bigger than that sub-block, the block itself is
used. The full block is then generated with the fitted knobs and measured whole; if its
Tb.Th or Tb.Sp misses by more than :data:`REFIT_TOLERANCE`, the knobs are corrected once
(a Newton step with the search's Jacobian; at the bound of s, the wavelength alone by
target/measured) and the block is regenerated and measured again. Targets whose
BV/TV / (Tb.Th / (Tb.Th + Tb.Sp)) lies outside [0.4, 1.6] are refused (InputError).

Reproducibility: the noise comes from ``numpy.random.default_rng`` seeded with
(seed, stream), and every step after it (FFT, quantiles, measurement, search) is
deterministic, so the same seed and arguments give a bit-identical volume.
"""

from __future__ import annotations

import csv
import math
import time
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Optional

import numpy as np

from bonesph.errors import InputError
from bonesph.io.volume import Volume
from bonesph.morphometry.metrics import Morphometry

__all__ = [
    "BoneTargets",
    "SyntheticResult",
    "generate",
    "targets_from_specimens_csv",
    "gaussian_field",
    "cut_field",
    "BANDWIDTH",
    "SHAPE_MIN",
    "REFIT_TOLERANCE",
]

#: Relative bandwidth b of the spectral shell (standard deviation / k0) [-].
BANDWIDTH = 0.2
#: Lower bound of the shape knob s (strongest node rounding) [-].
SHAPE_MIN = -0.1
#: Full-block miss on Tb.Th or Tb.Sp (relative) above which the knobs are corrected once.
REFIT_TOLERANCE = 0.03
#: Default voxel size: twice the study's 17.33 um scan voxel [mm].
DEFAULT_VOXEL_MM = 0.03466

_BV_TV_RANGE = (0.02, 0.6)
_ANISOTROPY_RANGE = (0.2, 10.0)
_MIN_CELLS = 3.0          # block edge >= _MIN_CELLS * (Tb.Th + Tb.Sp)
_MIN_EDGE_VOXELS = 16
_MIN_TH_VOXELS = 2.0      # Tb.Th must span at least this many voxels
_MAX_VOXELS = 400_000_000
_TRIAL_CELLS = 6.0        # trial cube edge in trabecular cells (Tb.Th + Tb.Sp)
_TRIAL_EDGE = (48, 126)   # trial cube edge bounds [voxels]; 126^3 = 2.0 M
_MAX_TRIALS = 10
_FIT_TOLERANCE = 0.01     # trial search stops when both lengths are within 1 %
_RATIO_RANGE = (0.4, 1.6)  # accepted BV/TV / (Tb.Th / (Tb.Th + Tb.Sp)); the model spans ~0.55-1.25

ProgressCallback = Callable[[int, int], None]


@dataclass(frozen=True)
class BoneTargets:
    """Morphometry the synthetic bone is made to.

    Attributes:
        bv_tv: bone volume fraction BV/TV [-], in (0.02, 0.6).
        tb_th_mm: mean trabecular thickness Tb.Th [mm] (local thickness, as measured by
            :func:`bonesph.morphometry.measure`).
        tb_sp_mm: mean trabecular separation Tb.Sp [mm].
        anisotropy: elongation of the structure along z [-]; 1 = isotropic, 2 = every
            correlation length along z doubled.

    Raises:
        InputError: for values outside the ranges above or non-positive lengths.
    """

    bv_tv: float
    tb_th_mm: float
    tb_sp_mm: float
    anisotropy: float = 1.0

    def __post_init__(self) -> None:
        for name in ("bv_tv", "tb_th_mm", "tb_sp_mm", "anisotropy"):
            v = getattr(self, name)
            try:
                v = float(v)
            except (TypeError, ValueError):
                raise InputError(f"target {name} = {v!r} is not a number", f"give {name} as a number") from None
            if not math.isfinite(v):
                raise InputError(f"target {name} = {v} is not finite", f"give a finite {name}")
            object.__setattr__(self, name, v)
        lo, hi = _BV_TV_RANGE
        if not lo < self.bv_tv < hi:
            hint = " (it looks like a percentage: divide by 100)" if 1.0 < self.bv_tv < 100.0 else ""
            raise InputError(f"target BV/TV = {self.bv_tv:g} is outside ({lo:g}, {hi:g}){hint}",
                             f"give BV/TV as a fraction between {lo:g} and {hi:g}, e.g. 0.18")
        for name, label in (("tb_th_mm", "Tb.Th"), ("tb_sp_mm", "Tb.Sp")):
            if getattr(self, name) <= 0:
                raise InputError(f"target {label} = {getattr(self, name):g} mm is not positive",
                                 f"give {label} in mm, e.g. 0.2")
        alo, ahi = _ANISOTROPY_RANGE
        if not alo <= self.anisotropy <= ahi:
            raise InputError(f"anisotropy = {self.anisotropy:g} is outside [{alo:g}, {ahi:g}]",
                             "give the elongation along z as a factor, 1 for isotropic bone")
        ratio = self.bv_tv * (self.tb_th_mm + self.tb_sp_mm) / self.tb_th_mm
        rlo, rhi = _RATIO_RANGE
        if not rlo <= ratio <= rhi:
            raise InputError(
                f"targets BV/TV {self.bv_tv:g}, Tb.Th {self.tb_th_mm:g} mm, Tb.Sp {self.tb_sp_mm:g} mm do not "
                f"fit together: BV/TV / (Tb.Th / (Tb.Th + Tb.Sp)) = {ratio:.2f}, outside [{rlo:g}, {rhi:g}] "
                "(1 = parallel plates; real trabecular bone lies around 0.5-1)",
                "change Tb.Sp (or Tb.Th) so that BV/TV is near Tb.Th / (Tb.Th + Tb.Sp) times 0.5-1.2")

    @property
    def tb_n_per_mm(self) -> float:
        """Trabecular number Tb.N = (BV/TV) / Tb.Th [1/mm] (parallel-plate definition)."""
        return self.bv_tv / self.tb_th_mm

    def as_dict(self) -> dict:
        """Plain dictionary of the targets (with Tb.N)."""
        return {"bv_tv": self.bv_tv, "tb_th_mm": self.tb_th_mm, "tb_sp_mm": self.tb_sp_mm,
                "tb_n_per_mm": self.tb_n_per_mm, "anisotropy": self.anisotropy}


@dataclass(frozen=True, eq=False)
class SyntheticResult:
    """What :func:`generate` returns.

    Attributes:
        volume: the bone, bool data [z, y, x] (True = bone), cubic voxels.
        knobs: the fitted model parameters: ``wavelength_mm`` (2 pi / k0 [mm]),
            ``shape`` (s [-]), ``band_fraction`` (q [-]), ``gradient_coupling`` (the
            s < 0 term [-]), ``lower_level``/``upper_level`` (the cuts in units of the
            field's standard deviation; lower None for a one-level cut), ``bandwidth``,
            ``anisotropy``, ``ratio_reachable``, ``refit`` (whether the full block
            needed the one correction).
        measured: morphometry of the whole returned block, or None when the final
            measurement was switched off.
        trials: one dict per measured field, in order: ``stage`` ('fit' on the trial
            block, 'full' on the whole block), the knobs, ``shape_zyx``, ``bv_tv``,
            ``tb_th_mm``, ``tb_sp_mm``, ``seconds``.
    """

    volume: Volume
    knobs: dict
    measured: Optional[Morphometry]
    trials: list = field(default_factory=list)


def targets_from_specimens_csv(path: str | Path, specimen: int) -> BoneTargets:
    """Targets of one specimen from the study's morphometry table.

    The table has the columns ``specimen, tip, bv_tv_percent, tb_sp_mm, tb_n_per_mm,
    tb_th_mm, role``; lines starting with ``#`` are comments.

    Args:
        path: the CSV file (e.g. ``../shared/data/specimens.csv``).
        specimen: the number in the ``specimen`` column.

    Returns:
        BV/TV (converted from percent), Tb.Th and Tb.Sp of that row; isotropic.

    Raises:
        InputError: when the file is missing or unreadable, a column is missing, or no
            row has that specimen number.
    """
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as exc:
        raise InputError(f"cannot read the specimen table {path}: {exc.strerror or exc}",
                         "give the path of specimens.csv with --specimens-csv") from None
    lines = [ln for ln in text.splitlines() if ln.strip() and not ln.lstrip().startswith("#")]
    rows = list(csv.DictReader(lines))
    need = ("specimen", "bv_tv_percent", "tb_th_mm", "tb_sp_mm")
    if not rows or any(c not in rows[0] for c in need):
        raise InputError(f"{path}: expected the columns {', '.join(need)}",
                         "give the study's specimens.csv (columns specimen, tip, bv_tv_percent, ...)")
    found = []
    for row in rows:
        try:
            num = int(str(row["specimen"]).strip())
        except ValueError:
            continue
        found.append(num)
        if num == int(specimen):
            try:
                return BoneTargets(bv_tv=float(row["bv_tv_percent"]) / 100.0, tb_th_mm=float(row["tb_th_mm"]),
                                   tb_sp_mm=float(row["tb_sp_mm"]))
            except ValueError:
                raise InputError(f"{path}: specimen {specimen} has a non-numeric morphometry value",
                                 "fix that row of the table") from None
    raise InputError(f"{path}: no specimen {specimen} (the table has {', '.join(map(str, found)) or 'none'})",
                     f"choose one of {', '.join(map(str, found))}" if found else "check the file")


# --------------------------------------------------------------------------- the field


def _knob_terms(shape: float) -> tuple[float, float]:
    """(band fraction q, gradient coupling) of the shape knob s."""
    if shape >= 0.0:
        return 0.5 * shape * shape, 0.0
    return 0.0, shape


def _white_spectrum(shape_zyx: tuple[int, int, int], seed: int, stream: int) -> np.ndarray:
    """rfftn of unit white noise (complex64), reproducible from (seed, stream)."""
    import scipy.fft as sfft

    rng = np.random.default_rng(np.random.SeedSequence(entropy=int(seed) & (2**63 - 1), spawn_key=(stream,)))
    w = rng.standard_normal(shape_zyx, dtype=np.float32)
    spec = sfft.rfftn(w, workers=2, overwrite_x=True)
    del w
    return spec


def gaussian_field(white: np.ndarray, shape_zyx: tuple[int, int, int], voxel_mm: float, wavelength_mm: float,
                   anisotropy: float = 1.0, bandwidth: float = BANDWIDTH) -> np.ndarray:
    """Filter a white-noise spectrum with the Gaussian-shell density; return the field.

    Args:
        white: ``rfftn`` of white noise of shape ``shape_zyx`` (left unchanged).
        shape_zyx: real-space shape (nz, ny, nx).
        voxel_mm: cubic voxel edge [mm].
        wavelength_mm: 2 pi / k0 [mm].
        anisotropy: factor on the correlation lengths along z [-].
        bandwidth: shell standard deviation / k0 [-].

    Returns:
        The periodic field, float32, shape ``shape_zyx``, zero mean.
    """
    import scipy.fft as sfft

    nz, ny, nx = shape_zyx
    k0 = 2.0 * np.pi / wavelength_mm
    inv = np.float32(1.0 / (2.0 * (2.0 * bandwidth * k0) ** 2))  # amplitude = sqrt(S)
    kz = (2.0 * np.pi * sfft.fftfreq(nz, voxel_mm) * anisotropy).astype(np.float32)
    ky2 = ((2.0 * np.pi * sfft.fftfreq(ny, voxel_mm)) ** 2).astype(np.float32)[:, None]
    kx2 = ((2.0 * np.pi * sfft.rfftfreq(nx, voxel_mm)) ** 2).astype(np.float32)[None, :]
    kxy2 = ky2 + kx2
    out = np.empty_like(white)
    k0f = np.float32(k0)
    for iz in range(nz):  # one z-plane at a time: no full-size filter array
        k = np.sqrt(kxy2 + kz[iz] * kz[iz])
        k -= k0f
        k *= k
        k *= -inv
        np.exp(k, out=k)
        np.multiply(white[iz], k, out=out[iz])
    out[0, 0, 0] = 0
    return sfft.irfftn(out, s=shape_zyx, workers=2, overwrite_x=True)


def _grad2_inplace_periodic(f: np.ndarray) -> np.ndarray:
    """|grad f|^2 by central differences with periodic wrap (float32, unscaled)."""
    g = np.zeros_like(f)
    for ax in range(3):
        d = np.roll(f, -1, axis=ax)
        d -= np.roll(f, 1, axis=ax)
        d *= d
        g += d
        del d
    return g


def cut_field(f: np.ndarray, bv_tv: float, shape: float, crop: Optional[tuple[int, int, int]] = None) -> tuple:
    """Bone mask of a field by the two-level cut of the shape knob (see module docstring).

    Args:
        f: periodic field (float32); overwritten when ``shape < 0``.
        bv_tv: volume fraction to cut [-].
        shape: the shape knob s in [SHAPE_MIN, 1].
        crop: keep only ``f[:nz, :ny, :nx]`` of this shape (levels from the crop).

    Returns:
        (mask, lower_level, upper_level): bool mask and the levels in units of the
        field's standard deviation (lower = None for a one-level cut).
    """
    q, coupling = _knob_terms(shape)
    sd = float(np.std(f, dtype=np.float64)) or 1.0
    if coupling != 0.0:
        g = _grad2_inplace_periodic(f)
        g *= np.float32(coupling / float(np.mean(g, dtype=np.float64)))
        f *= np.float32(1.0 / sd)
        f += g
        f -= np.float32(coupling)
        del g
        sd = 1.0
    if crop is not None:
        f = f[: crop[0], : crop[1], : crop[2]]
    n = f.size
    k_bone = int(round(bv_tv * n))
    k1 = int(round(q * (1.0 - bv_tv) * n))
    k2 = min(k1 + k_bone, n - 1)
    flat = np.array(f, dtype=np.float32, copy=True).reshape(-1)
    kth = [k2] if k1 == 0 else [k1, k2]
    flat.partition(kth)
    u2 = flat[k2]
    u1 = flat[k1] if k1 > 0 else None
    del flat
    mask = f < u2
    if u1 is not None:
        mask &= f >= u1
    lower = float(u1) / sd if u1 is not None else None
    return mask, lower, float(u2) / sd


def _make_mask(white: np.ndarray, full_shape, crop, voxel_mm, bv_tv, lam, shape, anisotropy):
    f = gaussian_field(white, full_shape, voxel_mm, lam, anisotropy)
    mask, lo, hi = cut_field(f, bv_tv, shape, crop=crop)
    del f
    return np.ascontiguousarray(mask), lo, hi


# --------------------------------------------------------------------------- fitting


def _initial_knobs(t: BoneTargets) -> tuple[float, float]:
    """Warm start (wavelength_mm, shape) from a rough fit of the model's behaviour.

    Measured on 3.5 mm trial cubes at 0.03466 mm (band 0.2, isotropic): with the
    one-level cut (s = 0) Tb.Th/Tb.Sp ~ 0.48 (BV/TV / 0.19)^0.56, d ln(Tb.Th/Tb.Sp)/ds
    ~ -1.05 near s = 0, and sqrt(Tb.Th Tb.Sp) ~ 0.55 lambda.
    """
    ratio = t.tb_th_mm / t.tb_sp_mm
    ref = 0.48 * (t.bv_tv / 0.19) ** 0.56
    shape = float(np.clip(-math.log(ratio / ref) / 1.05, SHAPE_MIN, 0.9))
    lam = math.sqrt(t.tb_th_mm * t.tb_sp_mm) / 0.55
    return lam, shape


def _residual(m: Morphometry, t: BoneTargets) -> np.ndarray:
    return np.array([math.log(m.tb_th_mm / t.tb_th_mm), math.log(m.tb_sp_mm / t.tb_sp_mm)])


def _fit(targets: BoneTargets, measure_trial, lam0: float, s0: float, on_trial) -> tuple:
    """Broyden search on x = (ln lambda, s) for r = (ln Th/Th*, ln Sp/Sp*).

    Returns (lam, s, jacobian, best_record, at_bound).
    """
    x = np.array([math.log(lam0), s0])
    lo = np.array([-np.inf, SHAPE_MIN])
    hi = np.array([np.inf, 1.0])
    # prior Jacobian: both lengths scale with lambda; s mostly moves the ratio
    jac = np.array([[1.0, -1.2], [1.0, -0.15]])
    best = None
    r = None
    history = []
    for it in range(_MAX_TRIALS):
        m = measure_trial(math.exp(x[0]), float(x[1]))
        r_new = _residual(m, targets)
        err = float(np.max(np.abs(r_new)))
        rec = (err, math.exp(x[0]), float(x[1]), m)
        history.append((x.copy(), r_new))
        if best is None or err < best[0]:
            best = rec
        on_trial(it)
        if r is not None:
            dx = x - x_prev
            if np.linalg.norm(dx) > 1e-9:
                jac = jac + np.outer((r_new - r) - jac @ dx, dx) / float(dx @ dx)
        if err < _FIT_TOLERANCE:
            break
        r = r_new
        x_prev = x.copy()
        try:
            step = -np.linalg.solve(jac, r)
        except np.linalg.LinAlgError:
            step = -r.mean() * np.array([1.0, 0.0])
        at_lo = x[1] <= lo[1] + 1e-12 and step[1] < 0
        at_hi = x[1] >= hi[1] - 1e-12 and step[1] > 0
        if at_lo or at_hi:
            # s is pinned at its bound: split the error evenly (mean log residual -> 0)
            step = np.array([-(r[0] + r[1]) / (jac[0, 0] + jac[1, 0]), 0.0])
        step[0] = float(np.clip(step[0], -0.5, 0.5))
        step[1] = float(np.clip(step[1], -0.3, 0.3))
        x = np.clip(x + step, lo, hi)
        if np.linalg.norm(x - x_prev) < 1e-4:
            break
    err, lam, s, m = best
    at_bound = (s <= SHAPE_MIN + 1e-9 or s >= 1.0 - 1e-9) and err >= _FIT_TOLERANCE
    return lam, s, jac, best, at_bound


# --------------------------------------------------------------------------- generate


def _grid(size_mm, voxel_mm) -> tuple[int, int, int]:
    sx, sy, sz = size_mm
    return tuple(max(1, int(round(s / voxel_mm))) for s in (sz, sy, sx))  # type: ignore[return-value]


def _check_geometry(targets: BoneTargets, size_mm, voxel_mm: float) -> tuple[int, int, int]:
    try:
        size = tuple(float(s) for s in size_mm)
    except (TypeError, ValueError):
        raise InputError(f"block size {size_mm!r} is not three numbers", "give --size X Y Z in mm") from None
    if len(size) != 3 or not all(math.isfinite(s) and s > 0 for s in size):
        raise InputError(f"block size {size_mm!r} must be three positive lengths (x, y, z) in mm",
                         "give --size X Y Z in mm, e.g. --size 10 10 20")
    if not (math.isfinite(voxel_mm) and voxel_mm > 0):
        raise InputError(f"voxel size {voxel_mm!r} mm is not positive", "give --voxel-size MM, e.g. 0.03466")
    if targets.tb_th_mm < _MIN_TH_VOXELS * voxel_mm:
        raise InputError(f"target Tb.Th {targets.tb_th_mm:g} mm spans fewer than {_MIN_TH_VOXELS:g} voxels of "
                         f"{voxel_mm:g} mm", f"use --voxel-size {targets.tb_th_mm / 4:.4g} or smaller")
    cell = targets.tb_th_mm + targets.tb_sp_mm
    need = _MIN_CELLS * cell * max(1.0, targets.anisotropy ** 0.5)
    small = [f"{ax} = {s:g} mm" for ax, s in zip("xyz", size) if s < need]
    if small:
        raise InputError(f"block too small for the trabecular cell Tb.Th + Tb.Sp = {cell:g} mm: {', '.join(small)} "
                         f"(need at least {need:.3g} mm, {_MIN_CELLS:g} cells, along every axis)",
                         f"give --size with every edge >= {need:.3g} mm")
    shape = _grid(size, voxel_mm)
    if min(shape) < _MIN_EDGE_VOXELS:
        raise InputError(f"block of {shape[::-1]} voxels (x, y, z) is too coarse",
                         f"use a smaller --voxel-size (at least {_MIN_EDGE_VOXELS} voxels per edge)")
    if math.prod(shape) > _MAX_VOXELS:
        raise InputError(f"block of {shape[::-1]} voxels (x, y, z) = {math.prod(shape) / 1e6:.0f} M voxels is too "
                         f"large (limit {_MAX_VOXELS / 1e6:.0f} M)", "use a smaller --size or a larger --voxel-size")
    return shape


def generate(targets: BoneTargets, *, size_mm: tuple[float, float, float], voxel_size_mm: float = DEFAULT_VOXEL_MM,
             seed: int = 0, progress: Optional[ProgressCallback] = None,
             measure_full: bool = True) -> SyntheticResult:
    """Generate a synthetic trabecular bone block with the target morphometry.

    Args:
        targets: BV/TV, Tb.Th, Tb.Sp and anisotropy to meet.
        size_mm: block edges (x, y, z) [mm], in the order of ``--size X Y Z``; z is the
            array's first axis (the indentation axis).
        voxel_size_mm: cubic voxel edge [mm]; the default 0.03466 mm is twice the
            study's 17.33 um, so pooling by 4 gives its 0.1386 mm particle spacing.
        seed: random seed; the same seed and arguments give a bit-identical volume.
        progress: optional ``progress(done, total)`` callback (e.g. from
            :func:`bonesph.io.progress.progress_reporter`).
        measure_full: measure the whole generated block (about 1 s per M voxels) and
            correct the knobs once if Tb.Th or Tb.Sp misses by more than
            :data:`REFIT_TOLERANCE`. With False, ``measured`` is None and the knobs of
            the trial fit are used as they are.

    Returns:
        The :class:`SyntheticResult` (volume, knobs, measured morphometry, trials).

    Raises:
        InputError: for a block smaller than a few trabecular cells, a voxel too coarse
            for the thickness, or a bad size/voxel size.
    """
    import scipy.fft as sfft

    from bonesph.morphometry.metrics import measure

    if not isinstance(targets, BoneTargets):
        raise InputError(f"targets must be BoneTargets, got {type(targets).__name__}",
                         "build them with BoneTargets(bv_tv=..., tb_th_mm=..., tb_sp_mm=...)")
    voxel = float(voxel_size_mm)
    shape = _check_geometry(targets, size_mm, voxel)
    spacing = (voxel, voxel, voxel)
    t = targets
    trials: list[dict] = []
    total = [_MAX_TRIALS + (3 if measure_full else 1)]
    done = [0]

    def tick(n: int = 1) -> None:
        done[0] = min(done[0] + n, total[0])
        if progress is not None:
            progress(done[0], total[0])

    if progress is not None:
        progress(0, total[0])

    # trial block: a periodic cube of ~_TRIAL_CELLS cells, or the block itself if smaller
    cell_vox = (t.tb_th_mm + t.tb_sp_mm) / voxel
    edge = int(np.clip(round(_TRIAL_CELLS * cell_vox * max(1.0, t.anisotropy) ** (1 / 3)), *_TRIAL_EDGE))
    edge = sfft.next_fast_len(edge, real=True)
    if edge > _TRIAL_EDGE[1]:
        edge = _TRIAL_EDGE[1]
    full_pad = tuple(sfft.next_fast_len(n, real=True) for n in shape)
    use_block = math.prod(shape) <= edge ** 3
    if use_block:
        trial_shape, trial_crop, trial_stream = full_pad, shape, 0
    else:
        trial_shape, trial_crop, trial_stream = (edge, edge, edge), None, 1
    white = _white_spectrum(trial_shape, seed, trial_stream)

    def measure_trial(lam: float, s: float) -> Morphometry:
        t0 = time.perf_counter()
        mask, lo, hi = _make_mask(white, trial_shape, trial_crop, voxel, t.bv_tv, lam, s, t.anisotropy)
        m = measure(mask, spacing, source="synthetic trial block")
        trials.append({"stage": "full" if use_block else "fit", "wavelength_mm": lam, "shape": s,
                       "shape_zyx": list(mask.shape), "bv_tv": m.bv_tv, "tb_th_mm": m.tb_th_mm,
                       "tb_sp_mm": m.tb_sp_mm, "seconds": time.perf_counter() - t0})
        return m

    lam0, s0 = _initial_knobs(t)
    lam, s, jac, best, at_bound = _fit(t, measure_trial, lam0, s0, lambda it: tick())
    done[0] = _MAX_TRIALS
    tick(0)
    del white
    refit = False
    if use_block:
        # the trials were the block itself: regenerate the best one (deterministic)
        white = _white_spectrum(full_pad, seed, 0)
        mask, lo, hi = _make_mask(white, full_pad, shape, voxel, t.bv_tv, lam, s, t.anisotropy)
        del white
        measured = best[3] if measure_full else None
        tick(total[0] - done[0])
    else:
        white = _white_spectrum(full_pad, seed, 0)
        mask, lo, hi = _make_mask(white, full_pad, shape, voxel, t.bv_tv, lam, s, t.anisotropy)
        tick()
        measured = None
        if measure_full:
            del white  # keep the peak low while measuring; regenerated if needed
            measured = _measure_full(mask, spacing, lam, s, trials)
            tick()
            r = _residual(measured, t)
            # at the bound of s only the scale can still be improved
            miss = abs(float(r.mean())) if at_bound else float(np.max(np.abs(r)))
            if miss > REFIT_TOLERANCE:
                refit = True
                total[0] += 2
                lam, s = _correct(lam, s, r, jac, at_bound)
                white = _white_spectrum(full_pad, seed, 0)
                del mask
                mask, lo, hi = _make_mask(white, full_pad, shape, voxel, t.bv_tv, lam, s, t.anisotropy)
                del white
                tick()
                measured = _measure_full(mask, spacing, lam, s, trials)
                tick()
            tick(total[0] - done[0])
        else:
            del white
            tick()
    if at_bound:
        m = measured if measured is not None else best[3]
        warnings.warn(
            f"synthetic bone: Tb.Th/Tb.Sp = {t.tb_th_mm / t.tb_sp_mm:.3f} at BV/TV {t.bv_tv:g} is beyond the model's "
            f"reach; closest block: Tb.Th {m.tb_th_mm:.3f} mm (target {t.tb_th_mm:g}), Tb.Sp {m.tb_sp_mm:.3f} mm "
            f"(target {t.tb_sp_mm:g})", UserWarning, stacklevel=2)
    q, coupling = _knob_terms(s)
    knobs = {"wavelength_mm": lam, "shape": s, "band_fraction": q, "gradient_coupling": coupling,
             "lower_level": lo, "upper_level": hi, "bandwidth": BANDWIDTH, "anisotropy": t.anisotropy,
             "ratio_reachable": not at_bound, "refit": refit}
    meta = {"generator": "bonesph.specimen.synthetic", "model": "two-level cut of a Gaussian random field",
            "targets": t.as_dict(), "seed": int(seed), "size_mm": [float(v) for v in size_mm],
            "knobs": dict(knobs), "largest_bone_cluster_fraction": _largest_cluster_fraction(mask)}
    source = (f"synthetic bone (BV/TV {t.bv_tv:g}, Tb.Th {t.tb_th_mm:g} mm, Tb.Sp {t.tb_sp_mm:g} mm, "
              f"anisotropy {t.anisotropy:g}, seed {int(seed)})")
    vol = Volume(data=mask, spacing_mm=spacing, source=source, metadata=meta)
    return SyntheticResult(volume=vol, knobs=knobs, measured=measured, trials=trials)


def _measure_full(mask, spacing, lam, s, trials) -> Morphometry:
    from bonesph.morphometry.metrics import measure

    t0 = time.perf_counter()
    m = measure(mask, spacing, source="synthetic block")
    trials.append({"stage": "full", "wavelength_mm": lam, "shape": s, "shape_zyx": list(mask.shape),
                   "bv_tv": m.bv_tv, "tb_th_mm": m.tb_th_mm, "tb_sp_mm": m.tb_sp_mm,
                   "seconds": time.perf_counter() - t0})
    return m


def _correct(lam: float, s: float, r: np.ndarray, jac: np.ndarray, at_bound: bool) -> tuple[float, float]:
    """One Newton step from the full-block residual with the trial fit's Jacobian."""
    step = None
    if not at_bound:
        try:
            step = -np.linalg.solve(jac, r)
        except np.linalg.LinAlgError:
            step = None
    if step is None or not np.all(np.isfinite(step)):
        step = np.array([-(r[0] + r[1]) / 2.0, 0.0])
    step[0] = float(np.clip(step[0], -0.3, 0.3))
    step[1] = float(np.clip(step[1], -0.2, 0.2))
    return lam * math.exp(step[0]), float(np.clip(s + step[1], SHAPE_MIN, 1.0))


def _largest_cluster_fraction(mask: np.ndarray) -> float:
    """Share of the bone in its largest 6-connected cluster [-]."""
    from scipy import ndimage as ndi

    lab, n = ndi.label(mask)
    if n == 0:
        return 0.0
    counts = np.bincount(lab.ravel())
    del lab
    return float(counts[1:].max() / counts[1:].sum())

"""Synthetic trabecular bone made to order: target BV/TV, Tb.Th, Tb.Sp, and the fabric
(DA and main direction, or a scan's whole MIL tensor) and Conn.D; the twin of a scan.

Three models, all built on band-limited Gaussian random fields:

- **perforated sheets** (``model='perforated'``): sheets around the median level of a
  field f1, perforated where a second, independent field f2 is highest
  (:func:`perforated_cut`). The hole share sets Tb.Th / Tb.Sp at a given BV/TV, the
  wavelength both lengths, the size of the holes (wavelength of f2 over that of f1) the
  Conn.D. Both fields are stretched by the same matrix A (:func:`stretch_matrix`), which
  gives the MIL fabric A^-2 for an affine image of an isotropic structure; the exponent
  of the stretch is searched until the block's DA meets the target. The model of the
  earlier twins and of the validation studies' specimens (kept bit for bit).
- **nodal sheets** (``model='nodal'``; the default whenever a fabric or a Conn.D is
  asked for, so for every twin of a scan): the perforated sheets with a narrower
  spectrum (relative bandwidth 0.12 instead of 0.2) and thickened where the field is
  flat, at the sheets' junctions (:func:`sheet_weight`, node exponent -0.25; 0 where
  the sheets would then be too thick to perforate), with the MIL DA matched and the
  hole size chosen for the Conn.D. On the 127 femoral cubes it met the MIL DA and the
  Conn.D with the stiffness where the perforated model met the stiffness only by
  over-stretching the fabric (docs/synthetic.md, benchmarks/twins.py).
- **two-level cut** (``model='two-cut'``; the default for morphometry alone, as before,
  bit for bit): described below.

Why sheet models: on 2 mm femoral cubes (docs/synthetic.md) twins made by the
two-level cut to the real cube's BV/TV, Tb.Th and Tb.Sp came out 1.2-1.4x softer with a
tenth of its Conn.D; matching the fabric as well, broader spectra, a union of two sheet
systems (Conn.D matched), SMI matching or uniform-thickness sheets each left them
0.65-0.85x as stiff or missed Tb.Th by 10-16 %, while perforated sheets met BV/TV,
Tb.Th, Tb.Sp, DA and SMI together and came within 0.88-0.96x in the mean of C11, C22,
C33. With the stiffness fabric match (``fabric='stiffness'``) the twins of all 127
cubes had median twin/real C11, C22, C33 of 0.91, 1.00, 0.92 (benchmarks/twins.py).

The two-level cut:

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
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Callable, Optional

import numpy as np

from bonesph.errors import InputError
from bonesph.io.volume import Volume
from bonesph.morphometry.metrics import Morphometry, measure

__all__ = [
    "BoneTargets",
    "SyntheticResult",
    "generate",
    "targets_like",
    "specimen_da",
    "targets_from_specimens_csv",
    "perforated_cut",
    "stretch_matrix",
    "fabric_stretch",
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
#: Largest degree of anisotropy a target may ask for [-].
DA_MAX = 0.9
#: Hole wavelength over sheet wavelength of the perforated-sheet model, tried in this
#: order for a Conn.D target (the first alone without one) [-].
HOLE_SIZES = (0.5, 0.35, 0.25, 0.7, 1.0)
#: Relative bandwidth of the hole field's spectral shell [-].
HOLE_BANDWIDTH = 0.3
#: The hole field's fabric exponent over the sheets' (1: holes stretched like the sheets) [-].
HOLE_ELONGATION = 1.0
#: Largest share of the sheets' volume the perforations may take [-].
HOLES_MAX = 0.7
#: The generator's models: two-level cut of one field; sheets perforated by a second.
MODELS = ("two-cut", "perforated", "nodal")
#: The sheet models' recipes: the sheet field's relative bandwidth; the hole sizes (hole
#: wavelength over sheet wavelength) tried in order for a Conn.D target, the first alone
#: without one; the node exponents of :func:`sheet_weight` tried in order (the next
#: only when the sheets come out too thick to perforate). 'perforated' is the model of
#: the earlier twins, kept bit for bit; 'nodal' the twins' default since it met Conn.D
#: and the MIL DA with the stiffness (docs/synthetic.md).
_SHEETS = {
    "perforated": {"bandwidth": BANDWIDTH, "hole_sizes": HOLE_SIZES, "node_exponents": (0.0,)},
    "nodal": {"bandwidth": 0.12, "hole_sizes": (0.6, 0.45, 0.8, 0.35, 1.0), "node_exponents": (-0.25, 0.0)},
}
#: Hole share at or below which the sheets count as unperforated (the fit at its bound) [-].
_HOLES_PINNED = 0.02
#: Fabric exponent gamma of the first trial: stretch a_i = m_i^(-gamma/2) (measured: the
#: level cut and the voxels damp the affine prediction gamma = 1 to about 1/1.3) [-].
FABRIC_EXPONENT = 1.3
#: Fabric matches: 'mil' (the block's MIL DA = the target's), 'stiffness' and 'balanced'
#: (the stretch exponent found for the MIL DA times MECHANICAL_FABRIC_FACTOR or
#: BALANCED_FABRIC_FACTOR).
FABRIC_MATCHES = ("stiffness", "mil", "balanced")
#: Stretch exponent over the MIL-matched one that gives the real bone's mechanical
#: anisotropy: at the MIL DA of 11 femoral cubes the twins' max/min of C11, C22, C33 was
#: 1.34 against the cubes' 1.72 (median); with the exponent 2.2 (about 1.7x the MIL-matched
#: 1.3) it was 1.67, with DA 0.18 above the cubes' (docs/synthetic.md) [-].
MECHANICAL_FABRIC_FACTOR = 1.7
#: Stretch exponent over the MIL-matched one of the 'balanced' match (the nodal model's
#: default): on 12 femoral cubes' nodal twins 1.1 raised the median DA by 0.023 (all
#: within 0.05 of the cubes') and the stiffness anisotropy by 1.5 %, and C11 / C22 / C33
#: by 1.6 / 1.3 / 2.2 %; 1.2 put the DA +0.052 above (docs/synthetic.md) [-].
BALANCED_FABRIC_FACTOR = 1.1
#: DA miss of the trial block the fabric exponent's search stops at [-].
DA_TOLERANCE = 0.02
_DA_STEPS = 4
#: Default voxel size: twice the study's 17.33 um scan voxel [mm].
DEFAULT_VOXEL_MM = 0.03466

_BV_TV_RANGE = (0.02, 0.7)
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
        bv_tv: bone volume fraction BV/TV [-], in (0.02, 0.7).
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
    da: Optional[float] = None
    main_direction: tuple = (0.0, 0.0, 1.0)
    fabric_eigenvalues: Optional[tuple] = None
    fabric_eigenvectors: Optional[tuple] = None
    conn_d_per_mm3: Optional[float] = None

    def __post_init__(self) -> None:
        self._check_architecture()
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

    def _check_architecture(self) -> None:
        if self.fabric_eigenvalues is not None:
            ev = np.asarray(self.fabric_eigenvalues, dtype=float)
            vec = np.asarray(self.fabric_eigenvectors if self.fabric_eigenvectors is not None else np.eye(3), float)
            if ev.shape != (3,) or vec.shape != (3, 3) or not np.all(np.isfinite(ev)) or np.any(ev <= 0):
                raise InputError(f"fabric eigenvalues {self.fabric_eigenvalues!r} must be three positive numbers "
                                 "with three eigenvectors (x, y, z rows)",
                                 "give the fabric_eigenvalues and fabric_eigenvectors of bonesph morphometry --json")
            if abs(float(np.linalg.det(vec / np.linalg.norm(vec, axis=1, keepdims=True)))) < 0.9:
                raise InputError("the fabric eigenvectors are not orthogonal", "give the three eigenvectors as rows")
            order = np.argsort(ev)
            ev = ev[order] / ev.sum()
            object.__setattr__(self, "fabric_eigenvalues", tuple(float(v) for v in ev))
            object.__setattr__(self, "fabric_eigenvectors", tuple(tuple(float(c) for c in vec[i]) for i in order))
            da = 1.0 - ev[0] / ev[2]
            if self.da is not None and abs(float(self.da) - da) > 1e-6:
                raise InputError(f"da = {self.da:g} disagrees with the fabric eigenvalues (DA {da:.4f})",
                                 "give either da or the fabric eigenvalues")
            object.__setattr__(self, "da", float(da))
        if self.da is not None:
            try:
                da = float(self.da)
            except (TypeError, ValueError):
                raise InputError(f"da = {self.da!r} is not a number", "give DA in [0, 0.9]") from None
            if not 0.0 <= da <= DA_MAX:
                raise InputError(f"degree of anisotropy DA = {da:g} is outside [0, {DA_MAX:g}] (1 - smallest / "
                                 f"largest fabric eigenvalue; trabecular bone lies around 0.2-0.7)",
                                 f"give --da between 0 and {DA_MAX:g}")
            if float(self.anisotropy) != 1.0:
                raise InputError("both an anisotropy (elongation along z) and a DA / fabric were given",
                                 "give either --anisotropy or --da (with --main-direction)")
            object.__setattr__(self, "da", da)
        d = np.asarray(self.main_direction, dtype=float)
        if d.shape != (3,) or not np.all(np.isfinite(d)) or np.linalg.norm(d) == 0:
            raise InputError(f"main direction {self.main_direction!r} is not a vector (x, y, z)",
                             "give --main-direction X Y Z, e.g. 0 0 1")
        object.__setattr__(self, "main_direction", tuple(float(v) for v in d / np.linalg.norm(d)))
        if self.conn_d_per_mm3 is not None:
            try:
                cd = float(self.conn_d_per_mm3)
            except (TypeError, ValueError):
                raise InputError(f"Conn.D = {self.conn_d_per_mm3!r} is not a number", "give Conn.D in 1/mm^3") from None
            if not (math.isfinite(cd) and cd > 0):
                raise InputError(f"connectivity density Conn.D = {cd:g} /mm^3 is not positive (the generator makes "
                                 "connected networks only)", "give a positive --conn-d, or leave it out")
            object.__setattr__(self, "conn_d_per_mm3", cd)

    def fabric(self) -> Optional[tuple[np.ndarray, np.ndarray]]:
        """The target fabric as (eigenvalues ascending, sum 1; eigenvectors as rows (x, y, z)),
        or None for no fabric target. A DA alone gives a transversely isotropic fabric
        with the main direction (the smallest eigenvalue, longest intercept) along
        ``main_direction``."""
        if self.fabric_eigenvalues is not None:
            return np.array(self.fabric_eigenvalues), np.array(self.fabric_eigenvectors)
        if self.da is None:
            return None
        ev = np.array([1.0 - self.da, 1.0, 1.0]) / (3.0 - self.da)
        d = np.array(self.main_direction)
        helper = np.eye(3)[int(np.argmin(np.abs(d)))]
        u = helper - (helper @ d) * d
        u /= np.linalg.norm(u)
        return ev, np.stack([d, u, np.cross(d, u)])

    @property
    def tb_n_per_mm(self) -> float:
        """Trabecular number Tb.N = (BV/TV) / Tb.Th [1/mm] (parallel-plate definition)."""
        return self.bv_tv / self.tb_th_mm

    def as_dict(self) -> dict:
        """Plain dictionary of the targets (with Tb.N)."""
        d = {"bv_tv": self.bv_tv, "tb_th_mm": self.tb_th_mm, "tb_sp_mm": self.tb_sp_mm,
             "tb_n_per_mm": self.tb_n_per_mm, "anisotropy": self.anisotropy}
        if self.da is not None:
            fab = self.fabric()
            d.update(da=self.da, fabric_eigenvalues=[float(v) for v in fab[0]],
                     fabric_eigenvectors=[[float(c) for c in r] for r in fab[1]])
        if self.conn_d_per_mm3 is not None:
            d["conn_d_per_mm3"] = self.conn_d_per_mm3
        return d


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


#: DA = a + b BV/TV over the 128 real femoral cube images (benchmarks/results/fabric_fit.md:
#: r = -0.03, residual sd 0.097: DA is about 0.54 whatever the BV/TV).
DA_FIT = (0.5472, -0.0250)


def specimen_da(bv_tv: float) -> float:
    """The default DA of a synthetic specimen with no measured fabric: the straight line
    fitted to BV/TV over the 128 real femoral cube images of ../shared/data/femur_cubes
    (:data:`DA_FIT`, benchmarks/fabric_fit.py), clipped to [0, DA_MAX]. The study's six
    specimens get it with the main direction along z, the femoral-neck axis they were cut
    and indented along."""
    a, b = DA_FIT
    return float(np.clip(a + b * float(bv_tv), 0.0, DA_MAX))


def targets_like(m: Morphometry, *, conn_d: bool = True) -> BoneTargets:
    """The targets of a twin of a measured scan: its BV/TV, Tb.Th, Tb.Sp and MIL fabric
    (eigenvalues and eigenvectors, so the twin's main direction is the scan's own).

    Args:
        m: morphometry measured with ``architecture=True``
            (:func:`bonesph.morphometry.metrics.measure`).
        conn_d: also target the scan's Conn.D (through the hole size; the default, as the
            nodal model meets it with the stiffness; docs/synthetic.md).

    Raises:
        InputError: when the scan holds no bone or its architecture was not measured, or
            its values lie outside what the generator can make (the message names the
            limit).
    """
    if m.bv_tv <= 0 or not math.isfinite(m.tb_th_mm) or m.tb_th_mm <= 0:
        raise InputError(f"the scan holds no bone (BV/TV {m.bv_tv:g})",
                         "check the segmentation: --threshold, --window or --otsu")
    if m.fabric_eigenvalues is None:
        raise InputError("the scan's fabric was not measured", "measure it with architecture=True")
    return BoneTargets(bv_tv=m.bv_tv, tb_th_mm=m.tb_th_mm, tb_sp_mm=m.tb_sp_mm,
                       fabric_eigenvalues=tuple(m.fabric_eigenvalues), fabric_eigenvectors=tuple(m.fabric_eigenvectors),
                       conn_d_per_mm3=m.conn_d_per_mm3 if conn_d else None)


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


def stretch_matrix(anisotropy: float = 1.0, fabric: Optional[np.ndarray] = None,
                   directions: Optional[np.ndarray] = None) -> np.ndarray:
    """The spatial stretch A (3 x 3, symmetric positive definite, axes x, y, z) of the field.

    An isotropic structure S mapped by x -> A x has the MIL fabric tensor A^-T A^-1 up to
    a factor: a line of unit length along n in A S is a line of length |A^-1 n| in S, so
    it crosses |A^-1 n| / MIL_S interfaces, and 1 / MIL(n)^2 = n^T A^-2 n / MIL_S^2. So a
    fabric with eigenvalues m_i along unit vectors e_i is reached by stretching by
    a_i = m_i^(-1/2) along e_i (normalised to a geometric mean of 1; the wavelength fit
    sets the scale). In Fourier space the field's spectrum is evaluated at |A k|.

    Args:
        anisotropy: elongation along z alone (used when ``fabric`` is None).
        fabric: stretch factors a_i [-], shape (3,), along the rows of ``directions``.
        directions: unit vectors (x, y, z) as rows, shape (3, 3).
    """
    if fabric is None:
        return np.diag([1.0, 1.0, float(anisotropy)])
    a = np.asarray(fabric, dtype=float)
    e = np.asarray(directions, dtype=float)
    e = e / np.linalg.norm(e, axis=1, keepdims=True)
    return (e.T * a) @ e


def gaussian_field(white: np.ndarray, shape_zyx: tuple[int, int, int], voxel_mm: float, wavelength_mm: float,
                   anisotropy: float = 1.0, bandwidth: float = BANDWIDTH,
                   stretch: Optional[np.ndarray] = None) -> np.ndarray:
    """Filter a white-noise spectrum with the Gaussian-shell density; return the field.

    Args:
        white: ``rfftn`` of white noise of shape ``shape_zyx`` (left unchanged).
        shape_zyx: real-space shape (nz, ny, nx).
        voxel_mm: cubic voxel edge [mm].
        wavelength_mm: 2 pi / k0 [mm].
        anisotropy: factor on the correlation lengths along z [-] (when ``stretch`` is None).
        bandwidth: shell standard deviation / k0 [-].
        stretch: the spatial stretch A (x, y, z axes, :func:`stretch_matrix`); the
            spectrum is evaluated at |A k|.

    Returns:
        The periodic field, float32, shape ``shape_zyx``, zero mean.
    """
    import scipy.fft as sfft

    nz, ny, nx = shape_zyx
    k0 = 2.0 * np.pi / wavelength_mm
    inv = np.float32(1.0 / (2.0 * (2.0 * bandwidth * k0) ** 2))  # amplitude = sqrt(S)
    A = stretch_matrix(anisotropy) if stretch is None else np.asarray(stretch, dtype=float)
    M = (A @ A)[::-1, ::-1]  # |A k|^2 = k^T A^2 k, here in (z, y, x) order
    out = np.empty_like(white)
    k0f = np.float32(k0)
    diagonal = not np.any(M - np.diag(np.diag(M)))
    if diagonal:  # the axis-aligned case (float64 squares, as in every earlier version)
        az, ay, ax = np.sqrt(np.diag(M))
        kz = (2.0 * np.pi * sfft.fftfreq(nz, voxel_mm) * az).astype(np.float32)
        ky2 = ((2.0 * np.pi * sfft.fftfreq(ny, voxel_mm) * ay) ** 2).astype(np.float32)[:, None]
        kx2 = ((2.0 * np.pi * sfft.rfftfreq(nx, voxel_mm) * ax) ** 2).astype(np.float32)[None, :]
        kxy2 = ky2 + kx2
    else:
        m = M.astype(np.float32)
        kz = (2.0 * np.pi * sfft.fftfreq(nz, voxel_mm)).astype(np.float32)
        ky = (2.0 * np.pi * sfft.fftfreq(ny, voxel_mm)).astype(np.float32)[:, None]
        kx = (2.0 * np.pi * sfft.rfftfreq(nx, voxel_mm)).astype(np.float32)[None, :]
        kxy2 = m[1, 1] * ky * ky + m[2, 2] * kx * kx + 2 * m[1, 2] * ky * kx
    for iz in range(nz):  # one z-plane at a time: no full-size filter array
        z = kz[iz]
        if diagonal:
            k = np.sqrt(kxy2 + z * z)
        else:
            k = kxy2 + (m[0, 0] * z * z + 2 * m[0, 1] * z * ky + 2 * m[0, 2] * z * kx)
            np.sqrt(np.maximum(k, 0, out=k), out=k)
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


def sheet_weight(f: np.ndarray, main_direction, beta: float = 0.0, node_exponent: float = 0.0) -> np.ndarray:
    """Thickness weight of the sheets around the level f = 0: cutting |f| / w instead of
    |f| makes a sheet w times thicker where it is.

        w = (1 + beta (1 - (n . e)^2)) (|grad f|^2 / <|grad f|^2>)^(node_exponent / 2)

    with n = grad f / |grad f| the sheet's normal (central differences, periodic) and e
    the main direction (x, y, z).

    - beta > 0 thickens the sheets that contain the main direction (n normal to e) up
      to 1 + beta times the transverse ones (n along e): the interfaces' count, so the
      MIL fabric, barely moves, the material moves into the sheets that carry load
      along e.
    - node_exponent < 0 thickens the sheets where the field is flat, |grad f| small: at
      their junctions and where two sheets nearly touch (the nodes), and thins them
      in between; the plain cut's thickness 2u / |grad f| is already larger there, so
      this strengthens what the field does.

    Returns:
        w, float32, the shape of f.
    """
    g2 = _grad2_inplace_periodic(f)  # |grad f|^2, unscaled (the scale cancels below)
    np.maximum(g2, np.float32(1e-30), out=g2)
    ge = None
    if beta:
        e = np.asarray(main_direction, dtype=np.float64)
        e = e / np.linalg.norm(e)
        ge = np.zeros_like(f)
        for ax, c in enumerate(np.float32(v) for v in e[::-1]):  # array axes (z, y, x)
            d = np.roll(f, -1, axis=ax)
            d -= np.roll(f, 1, axis=ax)
            d *= c
            ge += d
            del d
        ge *= ge
        ge /= g2  # (n . e)^2
        np.subtract(np.float32(1.0), ge, out=ge)
        ge *= np.float32(beta)
        ge += np.float32(1.0)
    if node_exponent:
        g2 /= np.float32(np.mean(g2, dtype=np.float64))
        g2 **= np.float32(0.5 * node_exponent)
        if ge is not None:
            g2 *= ge
        return g2
    return ge if ge is not None else np.ones_like(f)


def perforated_cut(f1: np.ndarray, f2: np.ndarray, bv_tv: float, holes: float,
                   crop: Optional[tuple[int, int, int]] = None, weight: Optional[np.ndarray] = None) -> tuple:
    """Bone mask of the perforated-sheet model: sheets around the median level of f1,
    with the share ``holes`` of space, where f2 is highest, cut out of them.

    bone = |f1| < u and f2 < v, v the (1 - holes) quantile of f2 and u the order
    statistic of |f1| over the kept region that leaves exactly round(BV/TV N) voxels.
    The perforations make the sheets' thickness and spacing independent of their
    volume: at a given BV/TV more holes mean thicker sheets closer together (Tb.Th up,
    Tb.Sp down), and every hole through a sheet is a handle (Conn.D up). With a
    ``weight`` w (:func:`sheet_weight`) the sheets are |f1| / w < u: w times thicker.

    Returns:
        (mask, u in units of sd(f1), v in units of sd(f2)).
    """
    g = np.abs(f1)
    if weight is not None:
        g /= weight
    sd1 = float(np.std(f1, dtype=np.float64)) or 1.0
    sd2 = float(np.std(f2, dtype=np.float64)) or 1.0
    if crop is not None:
        g = g[: crop[0], : crop[1], : crop[2]]
        f2 = f2[: crop[0], : crop[1], : crop[2]]
    n = g.size
    k_bone = int(round(bv_tv * n))
    if holes > 0.0:
        kh = min(max(int(round((1.0 - holes) * n)), 1), n - 1)
        flat = np.array(f2, dtype=np.float32, copy=True).reshape(-1)
        flat.partition([kh])
        v = float(flat[kh])
        del flat
        keep = f2 < v
    else:
        v = math.inf
        keep = np.ones(g.shape, dtype=bool)
    kept = g[keep]
    k = min(max(k_bone, 1), kept.size - 1)
    kept.partition([k])
    u = float(kept[k])
    del kept
    mask = g < u
    mask &= keep
    return mask, u / sd1, v / sd2


def _make_mask(white, full_shape, crop, voxel_mm, bv_tv, lam, knob, anisotropy, stretch=None, white2=None,
               hole_size=None, hole_stretch=None, weight=None, bandwidth=BANDWIDTH):
    """The mask of one set of knobs: ``knob`` is the shape s of the two-level cut
    (``hole_size`` None) or the hole share of the perforated-sheet models; ``weight``
    (main direction, beta, node exponent) shapes the sheets' thickness
    (:func:`sheet_weight`), None for uniform."""
    f = gaussian_field(white, full_shape, voxel_mm, lam, anisotropy, bandwidth, stretch)
    if hole_size is None:
        mask, lo, hi = cut_field(f, bv_tv, knob, crop=crop)
    else:
        f2 = gaussian_field(white2, full_shape, voxel_mm, lam * hole_size, anisotropy, HOLE_BANDWIDTH,
                            stretch if hole_stretch is None else hole_stretch)
        w = sheet_weight(f, *weight) if weight is not None else None
        mask, lo, hi = perforated_cut(f, f2, bv_tv, knob, crop=crop, weight=w)
        del f2, w
    del f
    return np.ascontiguousarray(mask), lo, hi


def fabric_stretch(targets: BoneTargets, exponent: float) -> Optional[np.ndarray]:
    """The stretch A (x, y, z) that gives the targets' fabric: a_i = m_i^(-exponent/2)
    along the fabric's eigenvectors, geometric mean 1 (:func:`stretch_matrix`); None
    without a fabric target (then the z elongation ``anisotropy`` applies)."""
    fab = targets.fabric()
    if fab is None:
        return None
    ev, vec = fab
    a = ev ** (-0.5 * exponent)
    return stretch_matrix(fabric=a / np.prod(a) ** (1.0 / 3.0), directions=vec)


# --------------------------------------------------------------------------- fitting


def _initial_knobs(t: BoneTargets, model: str = "two-cut") -> tuple[float, float]:
    """Warm start (wavelength_mm, knob) from a rough fit of the model's behaviour.

    Perforated sheets (2 mm femoral cubes at 0.02 mm, BV/TV 0.17-0.27): sqrt(Tb.Th Tb.Sp)
    ~ 0.24 lambda, a hole share near 0.3.

    Measured on 3.5 mm trial cubes at 0.03466 mm (band 0.2, isotropic): with the
    one-level cut (s = 0) Tb.Th/Tb.Sp ~ 0.48 (BV/TV / 0.19)^0.56, d ln(Tb.Th/Tb.Sp)/ds
    ~ -1.05 near s = 0, and sqrt(Tb.Th Tb.Sp) ~ 0.55 lambda.
    """
    if model == "perforated":
        return math.sqrt(t.tb_th_mm * t.tb_sp_mm) / 0.24, 0.3
    ratio = t.tb_th_mm / t.tb_sp_mm
    ref = 0.48 * (t.bv_tv / 0.19) ** 0.56
    shape = float(np.clip(-math.log(ratio / ref) / 1.05, SHAPE_MIN, 0.9))
    lam = math.sqrt(t.tb_th_mm * t.tb_sp_mm) / 0.55
    return lam, shape


def _residual(m: Morphometry, t: BoneTargets) -> np.ndarray:
    return np.array([math.log(m.tb_th_mm / t.tb_th_mm), math.log(m.tb_sp_mm / t.tb_sp_mm)])


#: prior Jacobians d(ln Th, ln Sp)/d(ln lambda, knob): both lengths scale with lambda;
#: the shape s mostly lowers Th, the hole share raises Th and lowers Sp (measured)
_PRIOR = {"two-cut": ((1.0, -1.2), (1.0, -0.15)), "perforated": ((1.0, 0.35), (1.0, -0.35))}
_KNOB_BOUNDS = {"two-cut": (SHAPE_MIN, 1.0), "perforated": (0.0, HOLES_MAX)}


def _fit(targets: BoneTargets, measure_trial, lam0: float, s0: float, on_trial, model: str = "two-cut",
         max_trials: int = _MAX_TRIALS) -> tuple:
    """Broyden search on x = (ln lambda, knob) for r = (ln Th/Th*, ln Sp/Sp*); the knob
    is the shape s (two-cut) or the hole share (perforated).

    Returns (lam, knob, jacobian, best_record, at_bound).
    """
    s_min, s_max = _KNOB_BOUNDS[model]
    x = np.array([math.log(lam0), min(max(s0, s_min), s_max)])
    lo = np.array([-np.inf, s_min])
    hi = np.array([np.inf, s_max])
    jac = np.array(_PRIOR[model])
    best = None
    r = None
    history = []
    for it in range(max_trials):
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
    at_bound = (s <= s_min + 1e-9 or s >= s_max - 1e-9) and err >= _FIT_TOLERANCE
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
             measure_full: bool = True, model: Optional[str] = None,
             fabric: Optional[str] = None, thickening: float = 0.0) -> SyntheticResult:
    """Generate a synthetic trabecular bone block with the target morphometry.

    Args:
        targets: BV/TV, Tb.Th, Tb.Sp, and optionally the fabric (DA or the full MIL
            tensor) and Conn.D, to meet.
        size_mm: block edges (x, y, z) [mm], in the order of ``--size X Y Z``; z is the
            array's first axis (the indentation axis).
        voxel_size_mm: cubic voxel edge [mm]; the default 0.03466 mm is twice the
            study's 17.33 um, so pooling by 4 gives its 0.1386 mm particle spacing.
        seed: random seed; the same seed and arguments give a bit-identical volume.
        progress: optional ``progress(done, total)`` callback (e.g. from
            :func:`bonesph.io.progress.progress_reporter`).
        measure_full: measure the whole generated block (about 1 s per M voxels; the
            fabric and Conn.D too when they are targets) and correct the knobs once if
            Tb.Th or Tb.Sp misses by more than :data:`REFIT_TOLERANCE`. With False,
            ``measured`` is None and the knobs of the trial fit are used as they are.
        model: 'two-cut', 'perforated' or 'nodal' (module docstring); None = nodal when
            the targets hold a fabric or a Conn.D, else the two-level cut (as before the
            sheet models existed, so earlier blocks are reproduced bit for bit).
        fabric: how a fabric target is met: 'mil' (the block's MIL DA within
            :data:`DA_TOLERANCE` of the target), 'balanced' (that stretch times
            :data:`BALANCED_FABRIC_FACTOR`: the DA about 0.02 above the target, the
            stiffness a little more anisotropic; the default of the nodal model) or
            'stiffness' (the stretch that meets the MIL DA, strengthened by
            :data:`MECHANICAL_FABRIC_FACTOR`, so that the perforated model's stiffness
            is as anisotropic as real bone of that fabric; its DA then comes out about
            0.2 above the target; the default of the perforated model). None = the
            model's default.
        thickening: beta of :func:`sheet_weight` for the sheet models with a fabric
            target: the sheets that contain the main direction up to 1 + beta times as
            thick as the transverse ones (0: uniform; raises the stiffness anisotropy
            at a fixed MIL fabric, see docs/synthetic.md).

    Returns:
        The :class:`SyntheticResult` (volume, knobs, measured morphometry, trials).

    Raises:
        InputError: for a block smaller than a few trabecular cells, a voxel too coarse
            for the thickness, or a bad size/voxel size.
    """
    import scipy.fft as sfft

    if not isinstance(targets, BoneTargets):
        raise InputError(f"targets must be BoneTargets, got {type(targets).__name__}",
                         "build them with BoneTargets(bv_tv=..., tb_th_mm=..., tb_sp_mm=...)")
    t = targets
    fabric_target = t.fabric() is not None
    architecture = fabric_target or t.conn_d_per_mm3 is not None
    if model is None:
        model = "nodal" if architecture else "two-cut"
    if model not in MODELS:
        raise InputError(f"synthetic model {model!r} is unknown", f"choose one of {', '.join(MODELS)}")
    if fabric is None:
        fabric = "balanced" if model == "nodal" else "stiffness"
    if not (math.isfinite(float(thickening)) and float(thickening) >= 0.0):
        raise InputError(f"thickening = {thickening!r} is not a non-negative number",
                         "give beta >= 0 (0: sheets of uniform thickness)")
    if fabric not in FABRIC_MATCHES:
        raise InputError(f"fabric match {fabric!r} is unknown", f"choose one of {', '.join(FABRIC_MATCHES)}")
    if model == "two-cut" and t.conn_d_per_mm3 is not None:
        raise InputError("a Conn.D target needs the perforated-sheet model (the two-level cut has no knob left "
                         "for it)", "leave out --conn-d, or use --model nodal")
    voxel = float(voxel_size_mm)
    shape = _check_geometry(targets, size_mm, voxel)
    spacing = (voxel, voxel, voxel)
    trials: list[dict] = []
    perforated = model != "two-cut"
    fit_model = "perforated" if perforated else "two-cut"
    recipe = _SHEETS.get(model, _SHEETS["perforated"])
    bandwidth = recipe["bandwidth"] if perforated else BANDWIDTH
    hole_sizes = recipe["hole_sizes"] if perforated else (None,)
    hole_sizes = hole_sizes if t.conn_d_per_mm3 is not None else hole_sizes[:1]
    node_exponents = recipe["node_exponents"] if perforated else (0.0,)
    per_fit = _MAX_TRIALS if len(hole_sizes) == 1 else _MAX_TRIALS // 2 + 1
    total = [per_fit * len(hole_sizes) * len(node_exponents) + (per_fit + _DA_STEPS if fabric_target else 0)
             + (3 if measure_full else 1)]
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
    edge = min(sfft.next_fast_len(edge, real=True), _TRIAL_EDGE[1])
    full_pad = tuple(sfft.next_fast_len(n, real=True) for n in shape)
    # the perforated model fits on the block itself whenever it is no bigger than the
    # largest trial block: a 2 mm cube holds only ~7 cells per edge, and two such
    # realisations differ in DA by up to ~0.07 (measured on a femoral cube's twin)
    use_block = math.prod(shape) <= (_TRIAL_EDGE[1] if perforated else edge) ** 3
    if use_block:
        trial_shape, trial_crop, trial_stream = full_pad, shape, 0
    else:
        trial_shape, trial_crop, trial_stream = (edge, edge, edge), None, 1
    noise = {"white": _white_spectrum(trial_shape, seed, trial_stream),
             "white2": _white_spectrum(trial_shape, seed, trial_stream + 2) if perforated else None}
    cur = {"holes": hole_sizes[0], "exponent": FABRIC_EXPONENT if fabric_target else 0.0}
    cur["stretch"] = fabric_stretch(t, cur["exponent"])
    cur["hole_stretch"] = fabric_stretch(t, cur["exponent"] * HOLE_ELONGATION)
    beta = float(thickening) if perforated and fabric_target else 0.0
    main = t.fabric()[1][0] if fabric_target else np.array([0.0, 0.0, 1.0])

    def weight_spec(p: float):
        return (main, beta, p) if (beta or p) else None

    cur["weight"] = weight_spec(node_exponents[0])

    def trial_mask(lam: float, k: float) -> np.ndarray:
        return _make_mask(noise["white"], trial_shape, trial_crop, voxel, t.bv_tv, lam, k, t.anisotropy,
                          cur["stretch"], noise["white2"], cur["holes"], cur["hole_stretch"], cur["weight"],
                          bandwidth)[0]

    def measure_trial(lam: float, k: float) -> Morphometry:
        t0 = time.perf_counter()
        mask = trial_mask(lam, k)
        m = measure(mask, spacing, source="synthetic trial block")
        rec = {"stage": "full" if use_block else "fit", "model": model, "wavelength_mm": lam,
               ("hole_share" if perforated else "shape"): k, "shape_zyx": list(mask.shape), "bv_tv": m.bv_tv,
               "tb_th_mm": m.tb_th_mm, "tb_sp_mm": m.tb_sp_mm}
        if perforated:
            rec["hole_size"] = cur["holes"]
        if fabric_target:
            rec["fabric_exponent"] = cur["exponent"]
        if t.conn_d_per_mm3 is not None:
            from bonesph.morphometry.connectivity import measure_connectivity

            m = replace(m, conn_d_per_mm3=measure_connectivity(mask, spacing).conn_d_per_mm3)
            rec["conn_d_per_mm3"] = m.conn_d_per_mm3
        rec["seconds"] = time.perf_counter() - t0
        trials.append(rec)
        return m

    # 1. Tb.Th and Tb.Sp by (lambda, knob); with a Conn.D target, for each hole size in
    #    turn, keeping the one whose Conn.D comes nearest
    lam0, s0 = _initial_knobs(t, fit_model)
    fits = []
    #    and, where the sheets of a node exponent come out too thick for any perforation
    #    (the hole share at 0), the next node exponent
    for p in node_exponents:
        cur["weight"] = weight_spec(p)
        for hole in hole_sizes:
            cur["holes"] = hole
            start = done[0]
            fit = _fit(t, measure_trial, lam0, s0, lambda it: tick(), fit_model, per_fit)
            tick(max(0, start + per_fit - done[0]))
            fits.append(((p, hole), fit))
            lam0, s0 = fit[0], fit[1]
            if t.conn_d_per_mm3 is not None and abs(_conn_d_residual(fit[3][3], t)) < math.log(1.1):
                break  # within 10 %
        chosen = min((f for f in fits if f[0][0] == p), key=lambda f: _choice_score(f[1], t))
        if chosen[1][1] > _HOLES_PINNED:
            break
        s0 = max(s0, _initial_knobs(t, fit_model)[1])
    (node_exponent, hole), (lam, s, jac, best, at_bound) = min(fits, key=lambda f: _choice_score(f[1], t))
    cur["holes"] = hole
    cur["weight"] = weight_spec(node_exponent)
    # 2. the fabric: the exponent by a secant search on ln(1 - DA) of the trial block
    #    (nearly proportional to it), then Tb.Th and Tb.Sp refitted once
    if fabric_target and t.da > 0.0:
        from bonesph.morphometry.fabric import measure_fabric

        history = []
        for _ in range(_DA_STEPS):
            da = measure_fabric(trial_mask(lam, s), spacing).da
            trials[-1]["da"] = da
            history.append((cur["exponent"], math.log(max(1.0 - da, 1e-3))))
            if abs(da - t.da) <= DA_TOLERANCE:
                break
            goal = math.log(1.0 - t.da)
            (g0, y0), (g1, y1) = history[-2] if len(history) > 1 else (0.0, 0.0), history[-1]
            slope = (y1 - y0) / (g1 - g0) if abs(g1 - g0) > 1e-9 else y1 / max(g1, 1e-9)
            if slope >= 0.0:  # DA fell with a stronger stretch: noise; take the proportional model
                slope = y1 / max(g1, 1e-9)
            cur["exponent"] = float(np.clip(g1 + (goal - y1) / slope, 0.3, 3.0))
            cur["stretch"] = fabric_stretch(t, cur["exponent"])
            cur["hole_stretch"] = fabric_stretch(t, cur["exponent"] * HOLE_ELONGATION)
            tick()
        mil_exponent = cur["mil_exponent"] = cur["exponent"]
        if fabric != "mil":
            cur["exponent"] = mil_exponent * (MECHANICAL_FABRIC_FACTOR if fabric == "stiffness"
                                              else BALANCED_FABRIC_FACTOR)
            cur["stretch"] = fabric_stretch(t, cur["exponent"])
            cur["hole_stretch"] = fabric_stretch(t, cur["exponent"] * HOLE_ELONGATION)
        if len(history) > 1 or fabric != "mil":
            start = done[0]
            lam, s, jac, best, at_bound = _fit(t, measure_trial, lam, s, lambda it: tick(), fit_model, per_fit)
            tick(max(0, start + per_fit - done[0]))
    done[0] = total[0] - (3 if measure_full else 1)
    tick(0)
    noise.clear()  # the trial noise is no longer needed
    stretch, exponent, hole_stretch, weight = cur["stretch"], cur["exponent"], cur["hole_stretch"], cur["weight"]

    def full_mask(lam: float, k: float):
        w1 = _white_spectrum(full_pad, seed, 0)
        w2 = _white_spectrum(full_pad, seed, 2) if perforated else None
        return _make_mask(w1, full_pad, shape, voxel, t.bv_tv, lam, k, t.anisotropy, stretch, w2, hole, hole_stretch,
                          weight, bandwidth)

    refit = False
    mask, lo, hi = full_mask(lam, s)
    measured = None
    if use_block:
        # the trials were the block itself: the best one regenerated (deterministic)
        if measure_full:
            measured = best[3] if not architecture else _measure_full(mask, spacing, lam, s, trials, True)
        tick(total[0] - done[0])
    else:
        tick()
        if measure_full:
            measured = _measure_full(mask, spacing, lam, s, trials, architecture)
            tick()
            r = _residual(measured, t)
            # at the bound of the knob only the scale can still be improved
            miss = abs(float(r.mean())) if at_bound else float(np.max(np.abs(r)))
            if miss > REFIT_TOLERANCE:
                refit = True
                total[0] += 2
                lam, s = _correct(lam, s, r, jac, at_bound, fit_model)
                del mask
                mask, lo, hi = full_mask(lam, s)
                tick()
                measured = _measure_full(mask, spacing, lam, s, trials, architecture)
                tick()
            tick(total[0] - done[0])
        else:
            tick()
    if at_bound:
        m = measured if measured is not None else best[3]
        warnings.warn(
            f"synthetic bone: Tb.Th/Tb.Sp = {t.tb_th_mm / t.tb_sp_mm:.3f} at BV/TV {t.bv_tv:g} is beyond the "
            f"{model} model's reach; closest block: Tb.Th {m.tb_th_mm:.3f} mm (target {t.tb_th_mm:g}), Tb.Sp "
            f"{m.tb_sp_mm:.3f} mm (target {t.tb_sp_mm:g})", UserWarning, stacklevel=2)
    if perforated:
        knobs = {"model": model, "wavelength_mm": lam, "hole_share": s, "hole_size": hole, "sheet_level": lo,
                 "hole_level": hi, "bandwidth": bandwidth, "hole_bandwidth": HOLE_BANDWIDTH,
                 "node_exponent": node_exponent, "thickening": beta}
    else:
        q, coupling = _knob_terms(s)
        knobs = {"wavelength_mm": lam, "shape": s, "band_fraction": q, "gradient_coupling": coupling,
                 "lower_level": lo, "upper_level": hi, "bandwidth": BANDWIDTH}
    knobs.update(anisotropy=t.anisotropy, ratio_reachable=not at_bound, refit=refit)
    if fabric_target:
        knobs.update(fabric_match=fabric, fabric_exponent=exponent, mil_fabric_exponent=cur.get("mil_exponent"), stretch=[[float(v) for v in row] for row in stretch])
    meta = {"generator": "bonesph.specimen.synthetic",
            "model": ("sheets around the median level of a Gaussian random field, perforated by a second field"
                      if perforated else "two-level cut of a Gaussian random field"),
            "targets": t.as_dict(), "seed": int(seed), "size_mm": [float(v) for v in size_mm],
            "knobs": dict(knobs), "largest_bone_cluster_fraction": _largest_cluster_fraction(mask)}
    extra = "" if t.da is None else f", DA {t.da:.3g}"
    extra += "" if t.conn_d_per_mm3 is None else f", Conn.D {t.conn_d_per_mm3:.3g}/mm^3"
    source = (f"synthetic bone (BV/TV {t.bv_tv:g}, Tb.Th {t.tb_th_mm:g} mm, Tb.Sp {t.tb_sp_mm:g} mm"
              + (f", anisotropy {t.anisotropy:g}" if t.da is None else "") + f"{extra}, seed {int(seed)})")
    vol = Volume(data=mask, spacing_mm=spacing, source=source, metadata=meta)
    return SyntheticResult(volume=vol, knobs=knobs, measured=measured, trials=trials)


def _conn_d_residual(m: Morphometry, t: BoneTargets) -> float:
    """ln((Cd + c0) / (Cd* + c0)), c0 = 5 % of the target (a Conn.D can be <= 0)."""
    c0 = 0.05 * t.conn_d_per_mm3
    return math.log(max(m.conn_d_per_mm3 + c0, 1e-3 * c0) / (t.conn_d_per_mm3 + c0))


def _choice_score(fit: tuple, t: BoneTargets) -> float:
    """Which hole size's fit to keep: the Tb.Th/Tb.Sp miss, plus the Conn.D miss (log)."""
    err, m = fit[3][0], fit[3][3]
    if t.conn_d_per_mm3 is None:
        return err
    return 2.0 * err + abs(_conn_d_residual(m, t))


def _measure_full(mask, spacing, lam, s, trials, architecture: bool = False) -> Morphometry:
    t0 = time.perf_counter()
    m = measure(mask, spacing, source="synthetic block", architecture=architecture)
    rec = {"stage": "full", "wavelength_mm": lam, "shape": s, "shape_zyx": list(mask.shape),
           "bv_tv": m.bv_tv, "tb_th_mm": m.tb_th_mm, "tb_sp_mm": m.tb_sp_mm}
    if architecture:
        rec.update(da=m.da, conn_d_per_mm3=m.conn_d_per_mm3, smi=m.smi)
    rec["seconds"] = time.perf_counter() - t0
    trials.append(rec)
    return m


def _correct(lam: float, s: float, r: np.ndarray, jac: np.ndarray, at_bound: bool,
             model: str = "two-cut") -> tuple[float, float]:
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
    return lam * math.exp(step[0]), float(np.clip(s + step[1], *_KNOB_BOUNDS[model]))


def _largest_cluster_fraction(mask: np.ndarray) -> float:
    """Share of the bone in its largest 6-connected cluster [-]."""
    from scipy import ndimage as ndi

    lab, n = ndi.label(mask)
    if n == 0:
        return 0.0
    counts = np.bincount(lab.ravel())
    del lab
    return float(counts[1:].max() / counts[1:].sum())

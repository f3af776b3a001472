"""The case file of one indentation run (TOML), validated before any computing starts.

A case names the specimen (a scan with its segmentation and pooling, a saved particle
specimen, or synthetic bone by morphometry and seed), the resin jacket, the materials,
the indenter, the loading and the outputs. Every key carries its unit in its name; a
value is a number in that unit or a string with another unit of the same dimension
(:mod:`bonesph.experiment.units`). Unknown keys, wrong types or units, a negative
modulus, an indenter wider than the specimen or a depth beyond it are errors naming the
key and the fix (:class:`~bonesph.errors.InputError`).

:func:`resolved_toml` writes the case back with every default filled in; the run folder
keeps it, so a run can be repeated from its own folder.

The tables that configure one of the solver's parameter dataclasses ([solver]:
:class:`~bonesph.sph.settings.SolverSettings`, [materials.bone]:
:class:`~bonesph.sph.materials.softened_von_mises.SoftenedVonMisesParams`,
[materials.resin]: :class:`~bonesph.sph.materials.resin.ResinParams`) are generated from
the dataclass: every field is a key of the same name, with the dataclass's default.
"""

from __future__ import annotations

import dataclasses
import math
import tomllib
import typing
from pathlib import Path
from typing import Any, ClassVar, Literal, Optional, Union

from pydantic import BaseModel, ConfigDict, Field, ValidationError, create_model, model_validator

from bonesph.errors import InputError
from bonesph.experiment.units import convert
from bonesph.sph.materials.resin import ResinParams
from bonesph.sph.materials.crushable_bone import CrushableBoneParams
from bonesph.sph.settings import SolverSettings

__all__ = ["Case", "load_case", "parse_case", "resolved_toml", "example_case", "material_file_bone",
           "SHARED_SPECIMENS_CSV"]

#: What a run reads of a specimen section besides the specimen itself when the specimen
#: is a file (the pooling is in the file): the jacket and the fill rule.
RUN_SPECIMEN_KEYS = ("resin_mm", "jacket", "wall_friction", "resin_bottom", "fill_rule", "partial_exponent",
                     "partial_strength_ratio", "resin_coarsening", "resin_fine_layers")
#: The fill fraction of each fill rule when the case gives none (specimen.fill_fraction).
DEFAULT_FILL_FRACTION = {"study": 0.5, "partial": 0.2}
#: the study's specimen table (packaged: bonesph/data/kulper2017_specimens.csv, the
#: same rows as ../shared/data/specimens.csv)
SHARED_SPECIMENS_CSV = Path(__file__).resolve().parents[1] / "data" / "kulper2017_specimens.csv"


class _Section(BaseModel):
    """A case-file table: unknown keys are errors; strings with units are converted."""

    model_config = ConfigDict(extra="forbid", frozen=True)
    #: keys whose name ends like a unit (units.SUFFIX_DIMENSION) but that carry none
    _unitless: ClassVar[frozenset[str]] = frozenset()

    @model_validator(mode="before")
    @classmethod
    def _units(cls, data: Any) -> Any:
        if isinstance(data, dict):
            return {k: v if k in cls._unitless else convert(v, k, k) for k, v in data.items()}
        return data


def _keys_of(params: type, *, notes: dict[str, str] | None = None, types: dict[str, Any] | None = None) -> dict:
    """The fields of a parameter dataclass as the keys of a case-file table, each with the
    dataclass's own default (the only one), for :func:`pydantic.create_model`.

    Args:
        params: the (frozen) dataclass the table configures; every field needs a default.
        notes: one-line descriptions by field (the comments of the example case).
        types: the case-file type of a field where it differs from the dataclass's (a
            TOML array for a tuple).

    Returns:
        {field name: (type, pydantic Field)} in the dataclass's order.
    """
    notes, types = notes or {}, types or {}
    hints = typing.get_type_hints(params)
    fields = dataclasses.fields(params)
    stale = (set(notes) | set(types)) - {f.name for f in fields}
    if stale:
        raise TypeError(f"{params.__name__} has no field(s) {', '.join(sorted(stale))}")
    keys = {}
    for f in fields:
        if f.default is dataclasses.MISSING:
            raise TypeError(f"{params.__name__}.{f.name} has no default for the case file")
        keys[f.name] = (types.get(f.name, hints[f.name]), Field(f.default, description=notes.get(f.name)))
    return keys


class SpecimenSection(_Section):
    """Where the particles come from, and how they are made."""

    source: Literal["synthetic", "scan", "file"] = "synthetic"
    # synthetic bone (source = "synthetic")
    bv_tv: Optional[float] = Field(None, description="target BV/TV [-]")
    tb_th_mm: Optional[float] = None
    tb_sp_mm: Optional[float] = None
    specimen_row: Optional[int] = Field(None, description="take the targets of this row of specimens_csv")
    specimens_csv: Optional[str] = None
    size_mm: tuple[float, float, float] = (10.0, 10.0, 20.0)
    anisotropy: float = 1.0
    da: Union[float, Literal["auto"], None] = Field(
        None, description="target degree of anisotropy of the MIL fabric [-] (the perforated-sheet model); "
                          "'auto' = the femoral cubes' DA at the target BV/TV (as `bonesph specimen synthetic "
                          "--specimen N` builds them); None = the two-level cut with anisotropy")
    main_direction: tuple[float, float, float] = (0.0, 0.0, 1.0)
    conn_d_per_mm3: Optional[float] = Field(None, description="target Conn.D [1/mm^3] (perforated-sheet model)")
    synthetic_model: Optional[Literal["two-cut", "perforated", "nodal"]] = Field(
        None, description="the generator's model (docs/synthetic.md); None = the two-level cut, or with da or "
                          "conn_d_per_mm3 the perforated sheets of the earlier studies (so they rerun bit for bit); "
                          "'nodal' is the model of bonesph specimen synthetic's twins")
    seed: int = 0
    # a scan (source = "scan") or a particle specimen file (source = "file")
    path: Optional[str] = None
    window: Optional[tuple[float, float]] = None
    otsu: bool = False
    variable: Optional[str] = None
    crop_voxels: Optional[tuple[int, int, int, int, int, int]] = None
    # voxels (synthetic: the generated voxel size; scan: overrides or supplies the header's)
    voxel_size_mm: Optional[float] = None
    # pooling and jacket
    pool: Optional[int] = None
    fill_fraction: Optional[float] = Field(None, description="a group with more bone than this becomes a particle; "
                                                            "default 0.5 (study rule), 0.2 (partial)")
    fill_rule: Literal["study", "partial"] = Field(
        "study", description="study: every particle is full bone (the reference study's rule); partial: each "
                             "particle's stresses are scaled by its group's bone fraction phi to the power "
                             "partial_exponent (partial-volume particles)")
    partial_exponent: Union[Literal["auto", "auto-yield"], float] = Field(
        "auto", description="k of the partial-volume stress scale phi^k; auto: measured per specimen so that the "
                            "model's elastic modulus along z equals that of a fine reference model of the scan "
                            "(bonesph.homogenization.partial_volume); auto-yield: so that its compressive yield "
                            "stress does (minutes per specimen)")
    partial_strength_ratio: float = Field(
        1.0, description="rho: the partial-volume particle's flow stresses scale as phi^(rho k), its modulus as "
                         "phi^k (1: both alike, the yield strain the tissue's; Gibson & Ashby's open-cell foam: "
                         "sigma_pl ~ phi^1.5 against E ~ phi^2, rho = 0.75); its yield and fracture strains "
                         "become the tissue's times phi^(k (rho - 1))")
    resin_mm: float = 1.0
    resin_bottom: bool = False
    jacket: Literal["particles", "wall", "bonded", "none"] = Field(
        "particles", description="resin as particles (the study), as a rigid frictionless confining wall on the "
                                 "four sides (a model reduction: no resin particles), as a rigid wall the bone's "
                                 "face layer is glued to (bonded: held still), or none (free sides)")
    wall_friction: float = Field(0.0, description="jacket = 'wall': Coulomb friction coefficient between the "
                                                   "bone's face layer and the wall (0: frictionless)")
    resin_coarsening: int = Field(
        1, description="jacket = 'particles': the resin as particles of k times the bone's spacing (k x k x k fine "
                       "jacket sites merged: the same resin volume and mass, smoothing length k h; a multi-"
                       "resolution model, bonesph.sph.model.Model.h_particle). 1: the study's, one spacing")
    resin_fine_layers: int = Field(
        0, description="resin_coarsening > 1: the layers of resin next to the bone kept at the bone's spacing (the "
                       "bone-resin bond at one resolution); the coarse particles begin beyond them")

    @property
    def fill(self) -> float:
        """The fill fraction in force: the given one, else the rule's default."""
        return DEFAULT_FILL_FRACTION[self.fill_rule] if self.fill_fraction is None else self.fill_fraction

    @model_validator(mode="after")
    def _check(self) -> "SpecimenSection":
        if self.source == "synthetic":
            given = [k for k in ("bv_tv", "tb_th_mm", "tb_sp_mm") if getattr(self, k) is not None]
            if self.specimen_row is None and len(given) != 3:
                raise ValueError("a synthetic specimen needs bv_tv, tb_th_mm and tb_sp_mm, or specimen_row "
                                 f"(given: {', '.join(given) or 'none'})")
            if self.specimen_row is not None and given:
                raise ValueError("give either specimen_row or bv_tv/tb_th_mm/tb_sp_mm, not both")
            if any(s <= 0 for s in self.size_mm):
                raise ValueError(f"size_mm = {list(self.size_mm)} must be positive")
        else:
            if not self.path:
                raise ValueError(f"source = '{self.source}' needs path (the {self.source} to read)")
        if self.source == "scan" and self.window is None and not self.otsu:
            raise ValueError("a scan needs a segmentation: window = [lo, hi] or otsu = true")
        if self.voxel_size_mm is not None and not self.voxel_size_mm > 0:
            raise ValueError(f"voxel_size_mm = {self.voxel_size_mm} must be positive")
        if self.pool is not None and self.pool < 1:
            raise ValueError(f"pool = {self.pool} must be a positive number of voxels")
        if self.fill_fraction is not None and not 0 <= self.fill_fraction < 1:
            raise ValueError(f"fill_fraction = {self.fill_fraction} must be in [0, 1)")
        if not isinstance(self.partial_exponent, str) and not 0 < self.partial_exponent <= 4:
            raise ValueError(f"partial_exponent = {self.partial_exponent} must be in (0, 4] (1: the bone "
                             "fraction itself, 2: the modulus-density power of trabecular bone)")
        if not 0 < self.partial_strength_ratio <= 2:
            raise ValueError(f"partial_strength_ratio = {self.partial_strength_ratio} must be in (0, 2] (1: the "
                             "strength scales with the modulus, 0.75: Gibson & Ashby's open-cell foam)")
        if self.partial_strength_ratio != 1.0 and self.fill_rule != "partial":
            raise ValueError("partial_strength_ratio applies to fill_rule = 'partial' only")
        if self.resin_mm < 0:
            raise ValueError(f"resin_mm = {self.resin_mm} must be >= 0")
        if not (math.isfinite(self.wall_friction) and self.wall_friction >= 0):
            raise ValueError(f"wall_friction = {self.wall_friction} must be a friction coefficient >= 0")
        if not 1 <= self.resin_coarsening <= 4:
            raise ValueError(f"resin_coarsening = {self.resin_coarsening} must be 1 (the study's resin particles) "
                             "to 4 (particles of 4 x the spacing)")
        if self.resin_fine_layers < 0:
            raise ValueError(f"resin_fine_layers = {self.resin_fine_layers} must be >= 0")
        if self.resin_coarsening > 1 and self.jacket != "particles":
            raise ValueError(f"resin_coarsening coarsens the resin particles (jacket = 'particles'), not jacket = "
                             f"'{self.jacket}': set jacket = 'particles' or leave resin_coarsening out")
        if self.wall_friction > 0 and self.jacket != "wall":
            raise ValueError(f"wall_friction acts on the rigid wall (jacket = 'wall'), not on jacket = "
                             f"'{self.jacket}': set jacket = 'wall' or leave wall_friction out")
        return self


_BoneKeys = create_model(
    "_BoneKeys", __base__=_Section, __module__=__name__,
    model=(Literal["softened_von_mises", "crushable_bone", "elastic"], "softened_von_mises"),
    **_keys_of(CrushableBoneParams, types={"curve": Optional[list[tuple[float, float]]]},
               notes={"curve": "(total strain, stress MPa) from yield",
                      "nonlocal_radius_mm": "softening by the plastic strain averaged over this radius (0: local)",
                      "plastic_poisson_ratio": "crushable_bone: plastic Poisson ratio of porous particles",
                      "densification_exponent": "crushable_bone: n of (phi / phi_0)^n (default: "
                                                "min(1, rho) k of the partial-volume particle; 0: no "
                                                "stiffening)"}))


class BoneSection(_BoneKeys):
    """The study's softened von Mises bone (SPEC section 3): the model, and every field of
    SoftenedVonMisesParams (an elastic bone uses E, nu and rho); model 'crushable_bone'
    the same tissue in partial-volume particles that crush (its two more fields,
    :mod:`bonesph.sph.materials.crushable_bone`); ``crack_band_mm`` makes
    the softening objective (experiment.material_params.crack_band_fracture_strain)."""

    crack_band_mm: Optional[float] = Field(
        None, description="the softening's energy per unit area is that of a band this wide with fracture_strain: "
                          "a particle of spacing h softens over (fracture_strain - f_r / E) x crack_band_mm / h "
                          "(Bazant & Oh 1983); None: fracture_strain at every spacing")

    @model_validator(mode="after")
    def _check(self) -> "BoneSection":
        from bonesph.experiment.material_params import bone_params

        if self.crack_band_mm is not None:
            if not (math.isfinite(self.crack_band_mm) and self.crack_band_mm > 0):
                raise ValueError(f"crack_band_mm = {self.crack_band_mm} must be a positive length [mm]")
            if self.curve is not None or self.model not in ("softened_von_mises", "crushable_bone"):
                raise ValueError("crack_band_mm scales the three-parameter softening (yield_stress_mpa, "
                                 "fracture_strain, residual_stress_mpa): give no curve, model softened_von_mises")
        crush_keys = {k for k in ("plastic_poisson_ratio", "densification_exponent")
                      if getattr(self, k) != type(self).model_fields[k].default}  # written-out defaults pass
        if crush_keys and self.model != "crushable_bone":
            raise ValueError(f"{', '.join(sorted(crush_keys))} set the crush of model crushable_bone, not "
                             f"{self.model}: set model = \"crushable_bone\" or leave them out")
        if self.nonlocal_radius_mm and self.model not in ("softened_von_mises", "crushable_bone"):
            raise ValueError("nonlocal_radius_mm regularises the softening of model softened_von_mises; an elastic "
                             "bone does not soften: leave it out")
        _as_value_error(bone_params, self)
        return self


_ResinKeys = create_model("_ResinKeys", __base__=_Section, __module__=__name__, **_keys_of(ResinParams))


class ResinSection(_ResinKeys):
    """The epoxy-putty jacket (elastic; optional yield): every field of ResinParams."""

    @model_validator(mode="after")
    def _check(self) -> "ResinSection":
        _as_value_error(ResinParams, **self.model_dump())
        return self


def _as_value_error(fn, *args, **kw):
    """Run a material constructor; its InputError becomes a validation error of the key."""
    try:
        return fn(*args, **kw)
    except InputError as exc:
        raise ValueError(f"{exc.problem}; {exc.fix}" if exc.fix else exc.problem) from None


class MaterialsSection(_Section):
    bone: BoneSection = BoneSection()
    resin: ResinSection = ResinSection()
    file: Optional[str] = Field(None, description="a material file (bonesph calibrate) replacing [materials.bone]")


class IndenterSection(_Section):
    """The rigid implant driven along +z: the analytic flat-ended or conical rod, or a
    surface mesh (``mesh``)."""

    tip: Literal["flat", "cone"] = "flat"
    mesh: Optional[str] = Field(None, description="an implant surface mesh (STL, OBJ, PLY) [mm] replacing the "
                                                  "analytic rod: its axis the mesh's z axis, its tip at the mesh's "
                                                  "largest z; tip then only names the compaction figure's kind")
    diameter_mm: float = 5.0
    vertex_angle_deg: float = 55.0
    friction: float = 0.15
    centre_xy_mm: Optional[tuple[float, float]] = None
    start_gap_mm: Optional[float] = None
    tilt_deg: float = Field(0.0, description="the implant's axis tilted from z by this angle about its tip "
                                             "(off-axis insertion)")
    tilt_azimuth_deg: float = Field(0.0, description="... towards this azimuth in x-y (0: +x, 90: +y)")

    @model_validator(mode="after")
    def _check(self) -> "IndenterSection":
        if not self.diameter_mm > 0:
            raise ValueError(f"diameter_mm = {self.diameter_mm} must be positive")
        if not 0 < self.vertex_angle_deg < 180:
            raise ValueError(f"vertex_angle_deg = {self.vertex_angle_deg} must be in (0, 180) (the full included "
                             "angle; the study's sharp tip: 55)")
        if not 0 <= self.friction <= 2:
            raise ValueError(f"friction = {self.friction} must be a Coulomb coefficient in [0, 2] (study: 0.15)")
        if self.start_gap_mm is not None and self.start_gap_mm < 0:
            raise ValueError(f"start_gap_mm = {self.start_gap_mm} must be >= 0")
        if not 0 <= self.tilt_deg <= 60:
            raise ValueError(f"tilt_deg = {self.tilt_deg} must be in [0, 60] (the axis's angle from z)")
        return self


#: the keys each phase kind takes (besides kind and speed_mm_s), and those it needs
_PHASE_KEYS = {
    "push": ({"depth_mm"}, {"depth_mm"}),
    "pull": ({"depth_mm"}, set()),
    "insert": ({"depth_mm", "pitch_mm", "hand"}, {"depth_mm", "pitch_mm"}),
    "turn": ({"angle_deg", "angular_speed_deg_s"}, {"angle_deg"}),
    "hold": ({"duration_s"}, set()),
    "lateral": ({"distance_mm", "direction_deg"}, {"distance_mm"}),
    "cycles": ({"count", "depth_min_mm", "depth_max_mm", "force_min_n", "force_max_n"}, {"count"}),
}


class PhaseSection(_Section):
    """One phase of the implant's motion (``[[loading.phases]]``; bonesph.experiment.phases)."""

    kind: Literal["push", "pull", "insert", "turn", "hold", "lateral", "cycles"]
    depth_mm: Optional[float] = Field(None, description="the tip's depth below the open face to go to (push, pull, "
                                                        "insert)")
    pitch_mm: Optional[float] = Field(None, description="insert: axial advance per turn (the screw's pitch)")
    hand: Optional[Literal["right", "left"]] = Field(None, description="insert: the thread's hand (default right)")
    angle_deg: Optional[float] = Field(None, description="turn: rotation about the axis (+: right-handed)")
    angular_speed_deg_s: Optional[float] = None
    duration_s: Optional[float] = Field(None, description="hold: how long (default: five P-wave transits)")
    distance_mm: Optional[float] = Field(None, description="lateral: how far, perpendicular to the axis")
    direction_deg: Optional[float] = Field(None, description="lateral: towards this azimuth in x-y (0: +x, 90: +y; "
                                                             "default 0)")
    count: Optional[int] = Field(None, description="cycles: how many")
    depth_min_mm: Optional[float] = None
    depth_max_mm: Optional[float] = None
    force_min_n: Optional[float] = None
    force_max_n: Optional[float] = None
    speed_mm_s: Optional[float] = Field(None, description="default: the loading's quasi-static speed")

    @model_validator(mode="after")
    def _check(self) -> "PhaseSection":
        allowed, needed = _PHASE_KEYS[self.kind]
        given = {k for k in self.model_fields_set if k not in ("kind", "speed_mm_s") and getattr(self, k) is not None}
        odd = sorted(given - allowed)
        if odd:
            raise ValueError(f"the {self.kind} phase takes no {', '.join(odd)} (it takes {', '.join(sorted(allowed))})")
        missing = sorted(needed - given)
        if missing:
            raise ValueError(f"the {self.kind} phase needs {', '.join(missing)}"
                             + (" (a pitch-coupled insertion advances one pitch per turn)" if "pitch_mm" in missing
                                else ""))
        for k in ("pitch_mm", "duration_s", "distance_mm", "speed_mm_s", "angular_speed_deg_s"):
            v = getattr(self, k)
            if v is not None and not v > 0:
                raise ValueError(f"{k} = {v} must be positive")
        if self.kind == "turn" and self.angle_deg == 0:
            raise ValueError("angle_deg = 0: a turn phase must turn")
        if self.kind == "cycles":
            if not self.count >= 1:
                raise ValueError(f"count = {self.count} must be at least 1")
            depths = self.depth_min_mm is not None or self.depth_max_mm is not None
            forces = self.force_min_n is not None or self.force_max_n is not None
            if depths == forces:
                raise ValueError("a cycles phase runs between two depths (depth_min_mm, depth_max_mm) or two forces "
                                 "(force_min_n, force_max_n): give one pair")
            lo, hi = ((self.depth_min_mm, self.depth_max_mm) if depths else (self.force_min_n, self.force_max_n))
            if lo is None or hi is None or not lo < hi:
                raise ValueError(f"the cycles' lower value {lo} must be below the upper {hi}")
        return self


class LoadingSection(_Section):
    """Displacement control and the support of the bottom face."""

    depth_mm: float = 10.0
    depth_from: Literal["zero_force", "contact"] = Field(
        "zero_force", description="depth counted from the re-zeroing point (the study's curves; from contact "
                                  "when the force has not reached zero_force_n by depth_mm) or from contact")
    support: Literal["fixed", "roller"] = "fixed"
    speed_mm_s: Optional[float] = Field(None, description="indenter speed; default: quasi-static choice")
    speed_fraction: float = Field(0.01, description="default speed as a fraction of the bone's P-wave speed")
    resin_mass_scaling: Optional[float] = Field(None, description="default: the resin's wave speed down to the bone's")
    kinetic_limit: float = Field(0.05, description="kinetic / internal energy above which the run warns")
    zero_force_n: float = Field(5.0, description="displacement is re-zeroed where the force first reaches this")
    ramp_mm: float = Field(0.1, description="the speed ramps up (half sine) over this displacement")
    phases: list[PhaseSection] = Field(default_factory=list,
                                       description="the implant's motion in phases ([[loading.phases]]); empty: "
                                                   "push in to depth_mm")

    @model_validator(mode="after")
    def _check(self) -> "LoadingSection":
        if not self.depth_mm > 0:
            raise ValueError(f"depth_mm = {self.depth_mm} must be positive")
        if self.speed_mm_s is not None and not self.speed_mm_s > 0:
            raise ValueError(f"speed_mm_s = {self.speed_mm_s} must be positive")
        if not 0 < self.speed_fraction <= 0.1:
            raise ValueError(f"speed_fraction = {self.speed_fraction} must be in (0, 0.1] (quasi-static: ~0.01)")
        if self.resin_mass_scaling is not None and self.resin_mass_scaling < 1:
            raise ValueError(f"resin_mass_scaling = {self.resin_mass_scaling} must be >= 1")
        for k in ("kinetic_limit", "zero_force_n", "ramp_mm"):
            if getattr(self, k) < 0:
                raise ValueError(f"{k} = {getattr(self, k)} must be >= 0")
        return self


#: the comments of the [solver] keys in the example case (the full story: SolverSettings)
_SOLVER_NOTES = {
    "kernel": 'or "wendland_c2"',
    "h_factor": "h = h_factor x spacing",
    "kernel_correction": "Randles-Libersky gradient correction (thin struts: see docs)",
    "correction_det_min": "a correction matrix with |det| below this is pseudo-inverted",
    "correction_min_singular": "s_min: smaller singular values of the correction are regularised (0 = exact)",
    "correction_order": "1 (linear fields exact) or 2 (quadratic too: bending; ~3x the cost)",
    "correction_min_pivot": "order 2 falls back to order 1 where a moment-matrix pivot is below this",
    "av_alpha": "Monaghan artificial viscosity, linear term (0 for wave propagation)",
    "av_beta": "... its quadratic term (shocks only)",
    "av_reconstruct": "viscosity on the approach less its linear part only (noise, jumps)",
    "artificial_stress_eps": "Gray-Monaghan-Swift artificial stress (0 = off)",
    "artificial_stress_n": "... its exponent n (GMS: 4)",
    "xsph_eps": "XSPH velocity smoothing (0 = off)",
    "cfl": "Courant number: dt = cfl h / (c + |v|max)",
    "mass_scaling": "density x this for every particle (inertia only; quasi-static runs)",
    "damping_per_s": "mass-proportional velocity damping c [1/s] (0 = off)",
    "dtype": 'or "float32"',
}

_SolverKeys = create_model("_SolverKeys", __base__=_Section, __module__=__name__,
                           **_keys_of(SolverSettings, notes=_SOLVER_NOTES))


class SolverSection(_SolverKeys):
    """Numerical settings: every field of bonesph.sph.settings.SolverSettings (its defaults,
    its checks), and the contact penalty of the case."""

    _unitless: ClassVar[frozenset[str]] = frozenset({"artificial_stress_n"})  # an exponent, not newtons
    contact_stiffness_factor: float = Field(1.0, description="contact penalty k = factor x E_bone x spacing "
                                                             "[N/mm]")

    def settings(self) -> SolverSettings:
        """The solver settings of this section."""
        return SolverSettings(**self.model_dump(include=set(_SolverKeys.model_fields)))

    @model_validator(mode="after")
    def _check(self) -> "SolverSection":
        _as_value_error(self.settings)  # out-of-range settings fail before any computing
        if not self.contact_stiffness_factor > 0:
            raise ValueError(f"contact_stiffness_factor = {self.contact_stiffness_factor} must be positive")
        return self


class OutputSection(_Section):
    """What is written, and how often (intervals in indenter displacement)."""

    sample_mm: float = Field(0.02, description="force_displacement.csv row interval")
    checkpoint_mm: float = Field(0.25, description="checkpoint (and resume point) interval")
    snapshot_mm: float = Field(0.5, description="ParaView particle snapshots")
    frame_mm: float = Field(0.1, description="video frames of the coronal slice")
    density_mm: float = Field(2.0, description="microCT-like density volumes and compaction maps")
    density_voxel_mm: Optional[float] = Field(None, description="voxel of the density volumes (default spacing/2)")
    smoothing_mm: float = Field(0.3466, description="Gaussian sigma of the compaction maps (study: 20 x 17.33 um)")
    video: bool = True

    @model_validator(mode="after")
    def _check(self) -> "OutputSection":
        for k in ("sample_mm", "checkpoint_mm", "snapshot_mm", "frame_mm", "density_mm", "smoothing_mm"):
            if not getattr(self, k) > 0:
                raise ValueError(f"{k} = {getattr(self, k)} must be positive")
        return self


class Case(_Section):
    """One indentation run."""

    name: str = "indentation"
    specimen: SpecimenSection = SpecimenSection(specimen_row=1)
    materials: MaterialsSection = MaterialsSection()
    indenter: IndenterSection = IndenterSection()
    loading: LoadingSection = LoadingSection()
    solver: SolverSection = SolverSection()
    output: OutputSection = OutputSection()


def parse_case(data: dict, *, source: str = "case", base_dir: Path | None = None) -> Case:
    """Validate a case dictionary.

    Args:
        data: the parsed TOML.
        source: the file name, for messages.
        base_dir: relative paths in the case are taken relative to this folder.

    Raises:
        InputError: naming every invalid key.
    """
    try:
        case = Case.model_validate(data)
    except ValidationError as exc:
        lines = []
        for err in exc.errors():
            loc = ".".join(str(p) for p in err["loc"] if not str(p).startswith("function-after"))
            msg = err["msg"].removeprefix("Value error, ")
            if err["type"] == "extra_forbidden":
                msg = "unknown key (check the spelling; `bonesph run --example flat` lists every key)"
            lines.append(f"{loc or '(top level)'}: {msg}")
        raise InputError(f"{source}: invalid case\n    " + "\n    ".join(lines),
                         "fix the keys above; every key and its unit is in `bonesph run --example flat`") from None
    if base_dir is not None:
        case = _absolute_paths(case, base_dir)
    _check_one_bone(case, source)
    return case


def material_file_bone(path: str) -> BoneSection:
    """``[materials.bone]`` of a material file (as written by ``bonesph calibrate``)."""
    p = Path(path)
    try:
        data = tomllib.loads(p.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise InputError(f"material file {p} does not exist", "give the path of a material .toml") from None
    except tomllib.TOMLDecodeError as exc:
        raise InputError(f"material file {p}: not valid TOML: {exc}", "fix the syntax at that line") from None
    bone = data.get("materials", {}).get("bone")
    if bone is None:
        raise InputError(f"material file {p} has no [materials.bone] table", "write the bone's parameters "
                         "under [materials.bone]")
    return parse_case({"materials": {"bone": bone}}, source=str(p)).materials.bone


def _check_one_bone(case: Case, source: str) -> None:
    """A material file replaces [materials.bone] (bone_model.bone_section). An inline table
    beside it is accepted only where it says nothing else: the defaults (what case records
    before 0.x wrote) or the file's own bone (what :func:`resolved_toml` writes)."""
    mats = case.materials
    if mats.file is None or "bone" not in mats.model_fields_set or mats.bone == BoneSection():
        return
    if mats.bone != material_file_bone(mats.file):
        raise InputError(f"{source}: [materials] names file = {mats.file!r} and a [materials.bone] table that "
                         "differs from the file's; the file's bone would replace the table's silently",
                         "give one of them: the file, or the [materials.bone] table")


def load_case(path: str | Path) -> Case:
    """Read and validate a case file (TOML).

    Raises:
        InputError: a missing or unreadable file, TOML syntax errors, invalid keys.
    """
    path = Path(path)
    if not path.is_file():
        raise InputError(f"case file {path} does not exist", "give the path of a .toml case "
                         "(`bonesph run --example flat > case.toml` writes one)")
    try:
        data = tomllib.loads(path.read_text(encoding="utf-8"))
    except tomllib.TOMLDecodeError as exc:
        raise InputError(f"{path}: not valid TOML: {exc}", "fix the syntax at that line") from None
    except UnicodeDecodeError:
        raise InputError(f"{path}: not a text file", "give a TOML case file") from None
    return parse_case(data, source=str(path), base_dir=path.parent)


def _absolute_paths(case: Case, base: Path) -> Case:
    spec = case.specimen
    upd = {}
    for key in ("path", "specimens_csv"):
        v = getattr(spec, key)
        if v is not None and not Path(v).is_absolute():
            upd[key] = str((base / v).resolve())
    mats = case.materials
    if mats.file is not None and not Path(mats.file).is_absolute():
        mats = mats.model_copy(update={"file": str((base / mats.file).resolve())})
    ind = case.indenter
    if ind.mesh is not None and not Path(ind.mesh).is_absolute():
        ind = ind.model_copy(update={"mesh": str((base / ind.mesh).resolve())})
    return case.model_copy(update={"specimen": spec.model_copy(update=upd), "materials": mats, "indenter": ind})


# ------------------------------------------------------------------------------- TOML out
def _toml_value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if math.isinf(v):
            return "inf" if v > 0 else "-inf"
        return repr(v)
    if isinstance(v, str):
        return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    raise TypeError(f"cannot write {type(v).__name__} to TOML")


def _toml_table(d: dict, prefix: str, out: list[str]) -> None:
    def table_list(v) -> bool:  # an array of tables ([[loading.phases]])
        return isinstance(v, list) and bool(v) and all(isinstance(x, dict) for x in v)

    scalars = {k: v for k, v in d.items() if not isinstance(v, dict) and not table_list(v) and v is not None}
    tables = {k: v for k, v in d.items() if isinstance(v, dict)}
    arrays = {k: v for k, v in d.items() if table_list(v)}
    if prefix and (scalars or not tables):
        out.append(f"\n[{prefix}]")
    for k, v in scalars.items():
        out.append(f"{k} = {_toml_value(v)}")
    for k, items in arrays.items():
        for item in items:
            out.append(f"\n[[{prefix}.{k}]]" if prefix else f"\n[[{k}]]")
            out.extend(f"{kk} = {_toml_value(vv)}" for kk, vv in item.items() if vv is not None)
    for k, v in tables.items():
        _toml_table(v, f"{prefix}.{k}" if prefix else k, out)


def resolved_toml(case: Case, header: str = "") -> str:
    """The case as TOML with every default filled in (unset optional keys are left out)."""
    out = [f"# {line}" if line else "#" for line in header.splitlines()]
    d = case.model_dump(mode="python")
    if case.materials.file is not None:  # record the bone the run uses: the file's
        try:
            d["materials"]["bone"] = material_file_bone(case.materials.file).model_dump(mode="python")
        except InputError:
            pass  # an unreadable file: the run will say so; the record keeps the case as given
    _toml_table(d, "", out)
    return "\n".join(out).lstrip("\n") + "\n"


_EXAMPLE = """\
# bonesph case: {title}
# Run it with `bonesph run case.toml --out run-folder`. Units are in the key names
# (mm, MPa, N, s, t/mm^3, deg); a value may also be a string with a unit of the same
# kind, e.g. diameter_mm = "0.5 cm" or youngs_modulus_mpa = "0.3 GPa".
name = "{name}"

[specimen]
source = "synthetic"        # "synthetic" (made to order), "scan" (microCT volume), "file" (bonesph specimen .h5)
specimen_row = 1            # the morphometry of the study's specimen 1 (its table ships with bonesph) ...
# bv_tv = 0.1788            # ... or give the targets yourself (BV/TV [-], Tb.Th and Tb.Sp [mm])
# tb_th_mm = 0.22
# tb_sp_mm = 0.54
size_mm = [10.0, 10.0, 20.0] # block X Y Z [mm]; z is the indentation axis (the study's block)
seed = 0                    # same seed -> the same bone, bit for bit
voxel_size_mm = 0.03466     # generated voxel (twice the study's 17.33 um)
pool = 4                    # n x n x n voxel groups -> one particle (4 x 0.03466 = the study's 0.1386 mm)
fill_rule = "study"         # "study": every particle is full bone; "partial": its stresses scaled by phi^k
# fill_fraction = 0.5       # a group with more bone than this becomes a particle (default 0.5 study, 0.2 partial)
partial_exponent = "auto"   # k of the partial-volume scale phi^k (phi = the group's bone fraction); "auto":
                            # measured on the scan so the model is as stiff as a fine reference model of it
partial_strength_ratio = 1.0 # rho: flow stresses scale as phi^(rho k), the modulus as phi^k (0.75: Gibson-Ashby)
resin_mm = 1.0              # epoxy jacket on the four sides [mm]
resin_bottom = false
jacket = "particles"        # "particles" (the study), "wall" (rigid frictionless confinement, no resin
                            # particles: a model reduction), "bonded" (a rigid jacket the face layer is glued
                            # to), "none" (free sides)
# wall_friction = 0.0       # jacket = "wall": Coulomb friction between the face layer and the wall
# For a scan instead:
# source = "scan"
# path = "scan.nrrd"        # NRRD, NIfTI, MHD, DICOM folder, TIFF, SkyScan folder, .mat, .npy
# window = [75, 255]        # greyscale window counted as bone (the study: 75-255 on 8 bit), or otsu = true
# voxel_size_mm = 0.01733   # only if the file's header has none
# pool = 8                  # the study's 8 x 8 x 8 groups

[materials.bone]            # softened von Mises (SPEC section 3, the study's calibrated values)
youngs_modulus_mpa = 300.0
poisson_ratio = 0.3
density_t_per_mm3 = 1.9e-9  # 1.9 g/cm^3 (assumption: the study gives none)
yield_stress_mpa = 5.0
fracture_strain = 0.5       # softening from f_y at eps_y = f_y/E down to f_r at eps_f
residual_stress_mpa = 1.0
# curve = [[0.01667, 5.0], [0.2, 3.0], [0.5, 1.0]]  # any tabulated uniaxial curve from the yield point
# crack_band_mm = 0.277     # softening objective: fracture_strain holds at this spacing, and a particle of
                            # spacing h softens over (fracture_strain - f_r/E) x 0.277 / h (Bazant & Oh 1983)
# nonlocal_radius_mm = 0.25  # or: soften by the plastic strain averaged over this radius (<= 2h; Bazant &
                            # Jirasek 2002), so a band cannot be thinner than about it at any spacing

[materials.resin]           # epoxy putty (assumption: the study gives no properties)
youngs_modulus_mpa = 2000.0
poisson_ratio = 0.35
density_t_per_mm3 = 1.7e-9

[indenter]
tip = "{tip}"               # "flat" or "cone"
# mesh = "implant.stl"      # or a surface mesh (STL, OBJ, PLY) [mm]: axis = the mesh's z axis, tip at its largest z
diameter_mm = 5.0
vertex_angle_deg = 55.0     # full included angle of the cone (used when tip = "cone")
friction = 0.15             # Coulomb, indenter-bone (the study)
# centre_xy_mm = [5.0, 5.0] # default: the centre of the bone block
# start_gap_mm = 0.07       # tip above the open face at the start (default half a particle spacing)

[loading]
depth_mm = 10.0             # indentation depth [mm] (the study: 10) ...
depth_from = "zero_force"   # ... counted from where the force first reaches zero_force_n, or "contact"
support = "fixed"           # bottom face: "fixed" (the study) or "roller" (v_z = 0 only)
speed_fraction = 0.01       # quasi-static: indenter speed = this x the bone's P-wave speed ...
# speed_mm_s = 4000.0       # ... or a speed of your own
# resin_mass_scaling = 9.0  # default: the resin's wave speed brought down to the bone's
kinetic_limit = 0.05        # warn when kinetic energy exceeds this fraction of internal energy
zero_force_n = 5.0          # the displacement is re-zeroed where the force first reaches this (the study)
ramp_mm = 0.1               # the speed ramps up smoothly over this travel

[solver]                    # the fields of bonesph.sph.settings.SolverSettings (the reasons: its docstring)
{solver}

[output]
sample_mm = 0.02            # force_displacement.csv row every ... of travel
checkpoint_mm = 0.25        # checkpoint (resume point)
snapshot_mm = 0.5           # ParaView snapshots (snapshots.pvd)
frame_mm = 0.1              # video frames
density_mm = 2.0            # density volumes (TIFF) and compaction maps (the study: every 2 mm)
smoothing_mm = 0.3466       # Gaussian sigma of the compaction maps (20 voxels of 17.33 um)
video = true
"""


def _example_keys(section: type[_Section]) -> str:
    """Every key of a table at its default, its description as the comment."""
    lines = []
    for key, f in section.model_fields.items():
        if f.default is None:
            continue
        line = f"{key} = {_toml_value(f.default)}"
        lines.append(f"{line:<27} # {f.description}" if f.description else line)
    return "\n".join(lines)


def example_case(tip: str) -> str:
    """A commented example case for a 'flat' or 'cone' tip (the study's settings)."""
    if tip not in ("flat", "cone"):
        raise InputError(f"--example {tip!r} is unknown", "choose --example flat or cone (print a case), or screw "
                         "or screw-quick (write and run the screw example)")
    title = ("the study's flat-ended 5 mm rod, 10 mm into specimen 1" if tip == "flat"
             else "the study's 55-degree conical 5 mm rod, 10 mm into specimen 4")
    text = _EXAMPLE.format(title=title, name=f"study-{tip}", tip=tip, solver=_example_keys(SolverSection))
    if tip == "cone":
        text = text.replace("specimen_row = 1            # the morphometry of row 1",
                            "specimen_row = 4            # the morphometry of row 4")
    return text

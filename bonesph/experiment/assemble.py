"""Case -> specimen -> solver model: the study's experiment set up from a validated case.

The frame is the specimen's (docs/conventions.md): the bone block occupies
[0, Lx] x [0, Ly] x [0, Lz], z = 0 is the open face the indenter enters, z = Lz the
supported bottom face. The indenter starts ``start_gap_mm`` above the open face and
travels ``start_gap_mm + depth_mm`` along +z; the reported displacement is the travel
past the open face (the study re-zeroes it where the force first reaches 5 N anyway).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np

from bonesph.errors import InputError
from bonesph.experiment.case import SHARED_SPECIMENS_CSV, Case
from bonesph.experiment.bone_model import (bone_section, crush_setup, material_file_bone, partial_volume_scale,
                                           scale_exponent)
from bonesph.experiment.material_params import bone_params, resin_params

__all__ = ["Experiment", "build_specimen", "build_experiment", "check_geometry", "bone_params", "resin_params",
           "coarsen_resin"]

#: The indenter must stop this many particle spacings above the fixed bottom layer.
BOTTOM_CLEARANCE_SPACINGS = 3


@dataclass(frozen=True, eq=False)
class Experiment:
    """The frozen pieces of one run.

    Attributes:
        model: the solver model (bonesph.sph.model.Model).
        specimen: the particle specimen it was built from.
        start_gap_mm: tip height above the open face at t = 0 [mm].
        travel_mm: nominal indenter travel, gap + depth [mm].
        max_travel_mm: the most the indenter may travel: gap + depth when the depth is
            counted from contact, gap + the room above the fixed bottom when it is counted
            from the re-zeroing point (the run stops at zero point + depth) [mm].
        speed_mm_s: indenter speed after the ramp [mm/s].
        resin_mass_scaling: density factor of the resin (inertia only).
        derived: the numbers the case left to bonesph (speed, scaling, stiffness, ...),
            for the run record.
    """

    model: object
    specimen: object
    start_gap_mm: float
    travel_mm: float
    max_travel_mm: float
    speed_mm_s: float
    resin_mass_scaling: float
    derived: dict


def _check_materials(case: Case) -> None:
    """Material parameters fail before anything is built (negative modulus, nu, ...)."""
    bone_params(case.materials.bone)
    resin_params(case)


def coarsen_resin(x: np.ndarray, vols: np.ndarray, mid: np.ndarray, phi: np.ndarray, bone_box, dx: float,
                  k: int, fine_layers: int = 0) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The resin jacket's lattice sites merged k x k x k into particles of spacing k dx.

    The ``fine_layers`` layers of resin next to the bone stay at the bone's spacing (the
    bond between bone and resin at one resolution). Beyond them the groups are counted
    outward from each face (and from the bone block's low corner along the faces), so no
    coarse particle straddles the bone's surface or the fine layers; a group cut by the
    jacket's outer face or a block side not a multiple of k keeps only its sites (a
    smaller particle: the resin's volume and mass are exactly those of the fine jacket).
    Each coarse particle sits at its sites' centroid with their summed volume and the
    smoothing length k h (h_scale k). Returns (x, volumes, material ids, bone fractions,
    h_scale) with the bone particles and the fine resin unchanged and first.
    """
    from bonesph.specimen.model import RESIN

    lo = np.asarray(bone_box[0], float)
    hi = np.asarray(bone_box[1], float)
    resin = mid == RESIN
    idx = np.flatnonzero(resin)
    xr = x[resin]
    keys = np.empty((xr.shape[0], 3), np.int64)
    depth = np.zeros(xr.shape[0], np.int64)  # layers out from the bone block (1: touching it)
    f = int(fine_layers)
    for a in range(3):
        g = int(round((hi[a] - lo[a]) / dx))
        i = np.floor((xr[:, a] - lo[a]) / dx).astype(np.int64)  # the fine site index (a centre: no tie)
        below, above = i < 0, i >= g
        depth = np.maximum(depth, np.where(below, -i, np.where(above, i - g + 1, 0)))
        sub = np.where(below, np.floor_divide(i + f, k), np.where(above, np.floor_divide(i - g - f, k), i // k))
        zone = np.where(below, 0, np.where(above, 2, 1))
        keys[:, a] = zone * (1 << 20) + sub + (1 << 19)
    merge = depth > f
    _, group, counts = np.unique(keys[merge], axis=0, return_inverse=True, return_counts=True)
    group = group.ravel()
    ng = counts.size
    vr = vols[idx[merge]]
    xm = xr[merge]
    vg = np.bincount(group, weights=vr, minlength=ng)
    xg = np.stack([np.bincount(group, weights=vr * xm[:, a], minlength=ng) for a in range(3)], axis=1) / vg[:, None]
    keep = np.ones(x.shape[0], bool)
    keep[idx[merge]] = False
    return (np.concatenate([x[keep], xg]), np.concatenate([vols[keep], vg]),
            np.concatenate([mid[keep], np.full(ng, RESIN, mid.dtype)]), np.concatenate([phi[keep], np.ones(ng)]),
            np.concatenate([np.ones(int(keep.sum())), np.full(ng, float(k))]))


def check_geometry(case: Case, box_lo, box_hi, spacing_mm: float) -> tuple[float, float, float]:
    """Indenter within the block and depth within the specimen.

    Args:
        box_lo, box_hi: bone block corners [mm].
        spacing_mm: particle spacing [mm].

    Returns:
        (centre x, centre y, start gap) [mm].

    Raises:
        InputError: an indenter wider than the specimen or off it, a depth beyond it.
    """
    ind, lo = case.indenter, case.loading
    lo_xy = np.asarray(box_lo, float)
    hi_xy = np.asarray(box_hi, float)
    cx, cy = ind.centre_xy_mm if ind.centre_xy_mm is not None else 0.5 * (lo_xy[:2] + hi_xy[:2])
    a = 0.5 * ind.diameter_mm
    width = float(min(hi_xy[0] - lo_xy[0], hi_xy[1] - lo_xy[1]))
    if ind.diameter_mm >= width:
        raise InputError(f"indenter.diameter_mm = {ind.diameter_mm:g} is not smaller than the specimen "
                         f"({width:g} mm across)", "give a smaller indenter or a wider specimen")
    if cx - a < lo_xy[0] or cx + a > hi_xy[0] or cy - a < lo_xy[1] or cy + a > hi_xy[1]:
        raise InputError(f"indenter at centre ({cx:g}, {cy:g}) mm with radius {a:g} mm reaches past the bone "
                         f"block x {lo_xy[0]:g}..{hi_xy[0]:g}, y {lo_xy[1]:g}..{hi_xy[1]:g} mm",
                         "move indenter.centre_xy_mm or leave it out (block centre)")
    height = float(hi_xy[2] - lo_xy[2])
    room = height - BOTTOM_CLEARANCE_SPACINGS * spacing_mm
    deepest = max([p.depth_mm or 0.0 for p in lo.phases] + [p.depth_max_mm or 0.0 for p in lo.phases]) \
        if lo.phases else lo.depth_mm  # phases: their depths (plan_motion checks them in order)
    if deepest > room:
        what = "loading.phases: depth" if lo.phases else "loading.depth_mm ="
        raise InputError(f"{what} {deepest:g} goes beyond the specimen: it is {height:g} mm "
                         f"high and the tip must stay {BOTTOM_CLEARANCE_SPACINGS} particle spacings above the "
                         "fixed bottom face", f"give a depth of at most {room:.3g} mm, or a longer specimen")
    gap = ind.start_gap_mm if ind.start_gap_mm is not None else 0.5 * spacing_mm
    return float(cx), float(cy), float(gap)


def precheck(case: Case) -> None:
    """Every check that needs no specimen: materials, and for synthetic bone the geometry
    (from size_mm) and the targets. Runs before any computing starts."""
    _check_materials(case)
    if case.materials.file is not None:
        material_file_bone(case.materials.file)
    if case.indenter.mesh is not None:
        from bonesph.sph.mesh_sdf import load_mesh

        load_mesh(case.indenter.mesh)
    s = case.specimen
    if s.source == "synthetic":
        from bonesph.specimen.synthetic import DEFAULT_VOXEL_MM

        _targets(case)
        vox = s.voxel_size_mm or DEFAULT_VOXEL_MM
        check_geometry(case, (0.0, 0.0, 0.0), s.size_mm, vox * (s.pool or 4))
    elif not Path(s.path).exists():
        raise InputError(f"specimen.path {s.path} does not exist", "give the path of the scan or specimen file")


def _targets(case: Case):
    from bonesph.specimen.synthetic import BoneTargets, specimen_da, targets_from_specimens_csv

    s = case.specimen
    if s.specimen_row is not None:
        t = targets_from_specimens_csv(s.specimens_csv or SHARED_SPECIMENS_CSV, s.specimen_row)
        bv_tv, tb_th, tb_sp = t.bv_tv, t.tb_th_mm, t.tb_sp_mm
    else:
        bv_tv, tb_th, tb_sp = s.bv_tv, s.tb_th_mm, s.tb_sp_mm
    # "auto": the femoral cubes' DA at this BV/TV, main direction as given (default z)
    da = specimen_da(bv_tv) if s.da == "auto" and bv_tv is not None else s.da
    return BoneTargets(bv_tv=bv_tv, tb_th_mm=tb_th, tb_sp_mm=tb_sp, anisotropy=s.anisotropy, da=da,
                       main_direction=s.main_direction, conn_d_per_mm3=s.conn_d_per_mm3)


def build_specimen(case: Case, *, progress: Callable[[int, int], None] | None = None, command: str = ""):
    """The particle specimen the case names (generated, read and pooled, or loaded)."""
    from bonesph.specimen.build import PoolingOptions, specimen_from_scan, specimen_from_volume
    from bonesph.specimen.segmentation import Segmentation

    s = case.specimen
    prov = {"command": command} if command else {}
    if s.source == "file":
        from bonesph.io.specimen_file import load_specimen

        return load_specimen(s.path)
    opts = PoolingOptions(group=s.pool or (4 if s.source == "synthetic" else 8), fill_fraction=s.fill,
                          resin_mm=s.resin_mm, resin_bottom=s.resin_bottom)
    def measure_exponent(volume, seg):
        return {"partial_volume": _measured_exponent(case, opts, volume, seg)}

    annotate = measure_exponent if s.fill_rule == "partial" and isinstance(s.partial_exponent, str) else None
    if s.source == "scan":
        spec, _ = specimen_from_scan(s.path, window=s.window, otsu=s.otsu, options=opts,
                                     voxel_size_mm=s.voxel_size_mm, variable=s.variable, crop_box=s.crop_voxels,
                                     provenance=prov, progress=progress, annotate=annotate)
        return spec
    from bonesph.specimen.synthetic import DEFAULT_VOXEL_MM, generate

    targets = _targets(case)
    architecture = targets.da is not None or targets.conn_d_per_mm3 is not None
    model = s.synthetic_model or ("perforated" if architecture else "two-cut")
    res = generate(targets, size_mm=s.size_mm, voxel_size_mm=s.voxel_size_mm or DEFAULT_VOXEL_MM, seed=s.seed,
                   progress=progress, model=model)
    prov.update({"seed": s.seed, "targets": targets.as_dict(), "generator_model": model})
    return specimen_from_volume(res.volume, Segmentation(lo=1, hi=1, method="binary"), opts,
                                morphometry=res.measured, provenance=prov, annotate=annotate)


def _measured_exponent(case: Case, opts, volume, seg) -> dict:
    """The partial-volume exponent of the case's pooling, measured on a central cube of
    the segmented voxels (bonesph.homogenization.partial_volume)."""
    from bonesph.homogenization.partial_volume import CUBE_MM, EXPONENT_BOUNDS, objective_exponent
    from bonesph.specimen.segmentation import window_mask

    sz, sy, sx = volume.spacing_mm
    if max(sz, sy, sx) > 1.0001 * min(sz, sy, sx):
        raise InputError(f"{volume.source}: voxels are not cubic ({sx:g} x {sy:g} x {sz:g} mm)",
                         "resample the scan to cubic voxels first (the particle lattice is cubic)")
    edge = min(int(CUBE_MM / sx) + 1, *volume.shape)
    nz, ny, nx = volume.shape
    z0, y0, x0 = (nz - edge) // 2, (ny - edge) // 2, (nx - edge) // 2
    cube = window_mask(np.asarray(volume.data[z0:z0 + edge, y0:y0 + edge, x0:x0 + edge]), seg)
    quantity = "yield" if case.specimen.partial_exponent == "auto-yield" else "modulus"
    from bonesph.experiment.compression import cube_yield_stress

    def yield_stress(cube_, voxel_mm, group, fill, k):
        return cube_yield_stress(cube_, voxel_mm, group, fill, k, case)

    fit = objective_exponent(cube, float(sx), group=opts.group, fill_fraction=opts.fill_fraction,
                             settings=case.solver.settings(), quantity=quantity,
                             measure=yield_stress if quantity == "yield" else None)
    if fit.clamped:  # the bound is no match: say so before a run on it, not after
        lo, hi = EXPONENT_BOUNDS
        ratio = fit.e_model / fit.e_reference if fit.e_reference > 0 else float("inf")
        raise InputError(f"partial_exponent = {case.specimen.partial_exponent!r}: no exponent in [{lo:g}, {hi:g}] "
                         f"gives the pooled model the reference's {fit.quantity} (at k = {fit.exponent:g} it is "
                         f"{ratio:.3g} x the reference, {fit.e_reference:.4g}; trials {fit.trials})",
                         "give partial_exponent a number, or match the other quantity ('auto' the modulus, "
                         "'auto-yield' the compressive yield)")
    out = fit.as_dict()
    if quantity == "yield":  # the yield match depends on the bone law: record which
        out["bone"] = bone_section(case).model_dump()
    return out


def _box_volume(specimen) -> float:
    lo, hi = np.asarray(specimen.bone_box_mm[0], float), np.asarray(specimen.bone_box_mm[1], float)
    return float(np.prod(hi - lo))


def build_experiment(case: Case, specimen) -> Experiment:
    """The solver model of the case on ``specimen``.

    Raises:
        InputError: anisotropic particle spacing, an empty specimen, bad geometry.
    """
    from bonesph.specimen.model import BONE, RESIN
    from bonesph.sph.indenters import Indenter
    from bonesph.sph.model import Loading, build_model

    sp = np.asarray(specimen.spacing_mm, float)
    if sp.max() - sp.min() > 1e-9 * sp.max():
        raise InputError(f"the specimen's particle spacing {sp.tolist()} mm is not the same along x, y, z",
                         "pool a scan with cubic voxels (resample it first)")
    dx = float(sp[0])
    jacket = case.specimen.jacket
    x = np.asarray(specimen.positions, float)
    vols = np.asarray(specimen.volumes, float)
    mid = np.asarray(specimen.material_ids)
    phi = np.asarray(specimen.bone_fraction, float)
    if jacket != "particles":  # the reductions model the jacket without resin particles
        keep = mid == BONE
        x, vols, mid, phi = x[keep], vols[keep], mid[keep], phi[keep]
    hsc = None
    k_resin = int(case.specimen.resin_coarsening)
    if jacket == "particles" and k_resin > 1 and np.any(mid == RESIN):
        x, vols, mid, phi, hsc = coarsen_resin(x, vols, mid, phi, specimen.bone_box_mm, dx, k_resin,
                                               case.specimen.resin_fine_layers)
    bone = np.flatnonzero(mid == BONE)
    resin = np.flatnonzero(mid == RESIN)
    if bone.size == 0:
        raise InputError("the specimen has no bone particles", "check the segmentation window and pooling")
    cx, cy, gap = check_geometry(case, specimen.bone_box_mm[0], specimen.bone_box_mm[1], dx)
    bone_sec = bone_section(case)
    bmod, bpar = bone_params(bone_sec, spacing_mm=dx)
    rmod, rpar = resin_params(case)
    lo = case.loading
    scaling = lo.resin_mass_scaling
    if scaling is None:  # bring the resin's wave speed down to the bone's (inertia only, quasi-static)
        scaling = max(1.0, (rpar.wave_speed / bpar.wave_speed) ** 2) if resin.size else 1.0
    rmod, rpar = resin_params(case, scaling)
    speed = lo.speed_mm_s if lo.speed_mm_s is not None else lo.speed_fraction * bpar.wave_speed
    if not math.isfinite(speed) or speed <= 0:
        raise InputError(f"indenter speed {speed!r} mm/s is not positive", "give loading.speed_mm_s > 0")
    ind = case.indenter
    from bonesph.sph.indenters import tilted_axis

    axis = tilted_axis(ind.tilt_deg, ind.tilt_azimuth_deg)
    if ind.mesh is not None:
        from bonesph.sph.indenters import mesh_indenter
        from bonesph.sph.mesh_sdf import load_mesh

        mesh = load_mesh(ind.mesh)
        indenter = mesh_indenter(mesh, spacing_mm=0.5 * dx, centre_xy=(cx, cy), tip_z=-gap, axis=axis,
                                 name=Path(ind.mesh).stem,
                                 source=str(ind.mesh))
        check_geometry(case.model_copy(update={"indenter": ind.model_copy(
            update={"diameter_mm": 2.0 * indenter.radius_mm, "centre_xy_mm": (cx, cy)})}),
            specimen.bone_box_mm[0], specimen.bone_box_mm[1], dx)
    elif ind.tip == "flat":
        indenter = Indenter.flat(diameter_mm=ind.diameter_mm, centre_xy=(cx, cy), tip_z=-gap, axis=axis)
    else:
        indenter = Indenter.cone(diameter_mm=ind.diameter_mm, vertex_angle_deg=ind.vertex_angle_deg,
                                 centre_xy=(cx, cy), tip_z=-gap, axis=axis)
    zmax = float(x[:, 2].max())
    # the bottom layer: within half its own spacing of the base (a coarse particle's centre
    # sits k dx / 2 above it)
    bottom = np.flatnonzero(x[:, 2] > zmax - 0.5 * dx * (1.0 if hsc is None else hsc))
    k_contact = case.solver.contact_stiffness_factor * bpar.youngs_modulus_mpa * dx
    axes = np.zeros((x.shape[0], 3), bool)  # velocity components held at zero
    if lo.support == "roller":
        axes[bottom, 2] = True
    if jacket == "wall":  # the face layer of the bone block slides on rigid walls: v normal = 0
        b_lo, b_hi = np.asarray(specimen.bone_box_mm[0]), np.asarray(specimen.bone_box_mm[1])
        for a in (0, 1):
            axes[:, a] |= (x[:, a] < b_lo[a] + dx) | (x[:, a] > b_hi[a] - dx)
    support = {"fixed": bottom} if lo.support == "fixed" else {}
    if jacket == "bonded":  # the face layer is held still: a rigid jacket the bone is glued to
        b_lo, b_hi = np.asarray(specimen.bone_box_mm[0]), np.asarray(specimen.bone_box_mm[1])
        face = np.zeros(x.shape[0], bool)
        for a in (0, 1):
            face |= (x[:, a] < b_lo[a] + dx) | (x[:, a] > b_hi[a] - dx)
        held = np.union1d(bottom if lo.support == "fixed" else np.empty(0, np.int64), np.flatnonzero(face))
        support["fixed"] = held.astype(np.int64)
        axes[face] = False
    on = np.flatnonzero(axes.any(axis=1))
    if on.size:
        support["roller"] = on.astype(np.int64)
        support["roller_axes"] = axes[on]
        if jacket == "wall" and case.specimen.wall_friction > 0:  # the side walls' friction, not the bottom's rollers
            support["roller_friction"] = np.where(axes[on, :2].any(axis=1), case.specimen.wall_friction, 0.0)
    gap = gap / float(axis[2])  # from here on along the implant's axis (the same for the study's +z)
    travel = gap + lo.depth_mm
    # depth counted from the re-zeroing point: the run goes on past gap + depth by the
    # displacement at which the force reaches zero_force_n (run._loop), up to the room
    # above the fixed bottom
    room = (float(specimen.bone_box_mm[1][2] - specimen.bone_box_mm[0][2])
            - BOTTOM_CLEARANCE_SPACINGS * dx) / float(axis[2])
    max_travel = gap + room if lo.depth_from == "zero_force" else travel
    plan = None
    if lo.phases:
        from bonesph.experiment.phases import HOLD_TRANSITS, plan_motion

        height = float(specimen.bone_box_mm[1][2] - specimen.bone_box_mm[0][2])
        plan = plan_motion(lo.phases, gap_mm=gap, v_ref=speed, ramp_s=2.0 * lo.ramp_mm / speed,
                           rim_mm=float(indenter.radius_mm), axis=axis,
                           hold_s=HOLD_TRANSITS * height / bpar.wave_speed, max_depth_mm=room)
        travel = max_travel = gap + room
    loading = Loading(indenter=indenter, indenter_speed_mm_s=speed, ramp_time_s=2.0 * lo.ramp_mm / speed,
                      stop_offset_mm=max_travel, friction_coefficient=ind.friction,
                      segments=plan.segments if plan is not None else (),
                      contact_stiffness_n_per_mm=k_contact, contact_radius_mm=0.5 * dx, **support)
    settings = case.solver.settings()
    scale, strain = partial_volume_scale(case, phi, mid == BONE, specimen.provenance)
    bpar, fraction = crush_setup(case, bmod, bpar, phi, mid == BONE, scale, specimen.provenance)
    mats = [("bone", bmod, bpar, bone)]
    if resin.size:
        mats.append(("resin", rmod, rpar, resin))
    model = build_model(x, spacing_mm=dx, materials=mats, settings=settings, loading=loading, volumes=vols,
                        stress_scale=scale, strain_scale=strain, bone_fraction=fraction, h_scale=hsc)
    derived = {
        "spacing_mm": dx, "particles": int(model.n), "bone_particles": int(bone.size),
        "resin_particles": int(resin.size), "resin_coarsening": k_resin if hsc is not None else 1,
        "resin_fine_layers": int(case.specimen.resin_fine_layers) if hsc is not None else None,
        "indenter_centre_xy_mm": [cx, cy], "start_gap_mm": gap,
        "travel_mm": travel, "max_travel_mm": max_travel, "depth_from": lo.depth_from, "speed_mm_s": speed, "speed_over_bone_wave_speed": speed / bpar.wave_speed,
        "bone_wave_speed_mm_s": bpar.wave_speed, "resin_mass_scaling": scaling,
        "contact_stiffness_n_per_mm": k_contact, "fixed_particles": int(bottom.size),
        "smoothing_length_mm": float(model.h), "jacket": jacket, "wall_friction": float(case.specimen.wall_friction),
        "roller_particles": int(on.size),
        "loading_time_s": travel / speed + lo.ramp_mm / speed,
        "fill_rule": case.specimen.fill_rule,
        "indenter_axis": [float(a) for a in axis],
    }
    if fraction is not None:
        derived["densification_exponent"] = float(bpar.densification_exponent)
    if bone_sec.crack_band_mm is not None:  # the softening of this spacing
        derived["bone_fracture_strain"] = float(bpar.fracture_strain)
    if plan is not None:
        derived["phases"] = [{"segment": k, "phase": g.phase, "kind": plan.kinds[k], "label": g.label,
                              "end": g.end, "target": g.target, "axial_mm_s": g.axial_mm_s,
                              "omega_rad_s": g.omega_rad_s} for k, g in enumerate(plan.segments)]
        derived["path_mm"] = plan.path_mm
    if scale is not None:
        derived["partial_exponent"] = float(scale_exponent(case, specimen.provenance))
        derived["partial_strength_ratio"] = float(case.specimen.partial_strength_ratio)
        derived["bone_volume_fraction_model"] = float((vols[bone] * phi[bone]).sum() / _box_volume(specimen))
    return Experiment(model=model, specimen=specimen, start_gap_mm=gap, travel_mm=travel, max_travel_mm=max_travel,
                      speed_mm_s=speed,
                      resin_mass_scaling=scaling, derived=derived)

"""The ``bonesph`` command line: a thin layer over the Python API.

Every user-fixable problem raises :class:`bonesph.errors.InputError`; :func:`main` prints
it with its fix and exits with code 2, leaving no partial output behind (all writers
write to a temporary name and rename).
"""

from __future__ import annotations

import json
import shlex
import sys
from pathlib import Path
from typing import Optional

import numpy as np
import typer

from bonesph.errors import EXIT_INPUT_ERROR, InputError
from bonesph.homogenization.settings import DEFAULT_FILL, STIFFNESS_DEFAULTS
from bonesph.specimen.build import PoolingOptions
from bonesph.specimen.synthetic import DEFAULT_VOXEL_MM

__all__ = ["app", "main"]

app = typer.Typer(
    name="bonesph",
    help="Implant indentation of trabecular bone with SPH. Units: mm, N, MPa, s, tonne.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
    rich_markup_mode=None,  # help texts carry units in [brackets]; show them literally
)
specimen_app = typer.Typer(help="Build and inspect particle specimens (scan or synthetic bone -> particles).",
                           no_args_is_help=True, rich_markup_mode=None)
app.add_typer(specimen_app, name="specimen")


def _print_version(value: bool) -> None:
    if value:
        from bonesph import __version__

        typer.echo(f"bonesph {__version__}")
        raise typer.Exit()


@app.callback()
def _main_options(version: bool = typer.Option(False, "--version", callback=_print_version, is_eager=True,
                                               help="Print the version and exit.")) -> None:
    """Implant indentation of trabecular bone with SPH. Units: mm, N, MPa, s, tonne."""


implant_app = typer.Typer(help="Parametric implants as watertight surface meshes (STL, OBJ, PLY) for "
                               "`[indenter] mesh = ...`: axis = the mesh's z axis, tip at its largest z [mm].",
                          no_args_is_help=True)
app.add_typer(implant_app, name="implant")


def _command_line() -> str:
    return "bonesph " + " ".join(shlex.quote(a) for a in sys.argv[1:])


def _progress(description: str):
    """A rich progress bar on a terminal, plain log lines otherwise; yields update(done, total)."""
    from bonesph.io.progress import progress_reporter

    return progress_reporter(description)


def _print_json(obj) -> None:
    from bonesph.io.jsonio import json_default

    typer.echo(json.dumps(obj, indent=2, default=json_default))


# The segmentation options every command that reads a scan takes (one definition each).
WINDOW_OPTION = typer.Option(None, "--window", help="Greyscale window LO HI counted as bone, inclusive (the "
                             "study: 75 255 on 8 bit).")
OTSU_OPTION = typer.Option(False, "--otsu", help="Segment by Otsu's threshold.")
THRESHOLD_OPTION = typer.Option(None, "--threshold", help="Bone = grey value >= T.")
DENSITY_WINDOW_OPTION = typer.Option(None, "--density-window", help="The bone window LO HI in mg HA/cm^3, through the "
                                     "density calibration of the file's header (Scanco AIM/ISQ).")
VOXEL_OPTION = typer.Option(None, "--voxel-size", help="Isotropic voxel size [mm] (overrides the header; "
                            "required when the file has none).")
VARIABLE_OPTION = typer.Option(None, "--variable", help="Variable name in a MATLAB .mat file.")
CROP_OPTION = typer.Option(None, "--crop", help="Volume of interest X0 Y0 Z0 X1 Y1 Z1 [voxel indices, half-open].")


@specimen_app.command("from-scan")
def specimen_from_scan_cmd(
    volume: Path = typer.Argument(..., help="Scan: .nrrd/.nhdr, .nii(.gz), .mhd/.mha, DICOM folder, "
                                  "TIFF (multipage or slice folder), SkyScan folder with *_rec.log, .mat, .npy, "
                                  "Scanco .aim/.isq."),
    out: Path = typer.Option(..., "--out", "-o", help="Specimen file to write (.h5)."),
    window: Optional[tuple[float, float]] = WINDOW_OPTION,
    otsu: bool = OTSU_OPTION,
    threshold: Optional[float] = THRESHOLD_OPTION,
    density_window: Optional[tuple[float, float]] = DENSITY_WINDOW_OPTION,
    pool: int = typer.Option(PoolingOptions().group, "--pool", help="Pooling group edge n [voxels]; particle "
                             "spacing = n x voxel size."),
    fill_fraction: float = typer.Option(PoolingOptions().fill_fraction, "--fill-fraction", help="A group becomes a "
                                        "particle when its bone fraction exceeds this [-]."),
    resin_mm: float = typer.Option(PoolingOptions().resin_mm, "--resin-mm", help="Resin jacket thickness on the "
                                   "four sides [mm]."),
    resin_bottom: bool = typer.Option(PoolingOptions().resin_bottom, "--resin-bottom", help="Also put a resin layer "
                                      "under the bottom face."),
    voxel_size: Optional[float] = VOXEL_OPTION,
    variable: Optional[str] = VARIABLE_OPTION,
    crop_box: Optional[tuple[int, int, int, int, int, int]] = CROP_OPTION,
    vtp: Optional[Path] = typer.Option(None, "--vtp", help="Also export the particles for ParaView (.vtp)."),
    morphometry: Optional[bool] = typer.Option(None, "--morphometry/--no-morphometry",
                                               help="Measure the segmented scan (default: when under 150 M voxels)."),
) -> None:
    """Turn a microCT scan into an SPH particle specimen (the study's n x n x n pooling rule)."""
    from bonesph.io.specimen_file import save_specimen
    from bonesph.specimen.build import PoolingOptions, specimen_from_scan

    _check_out_suffix(out)
    _check_segmentation_options(window or density_window, otsu, threshold)
    if window is not None and density_window is not None:
        raise InputError("--window and --density-window both given", "give one of them")
    with _progress("pooling voxels") as update:
        spec, morph = specimen_from_scan(
            volume, window=window, otsu=otsu, threshold=threshold, density_window=density_window,
            options=PoolingOptions(group=pool, fill_fraction=fill_fraction, resin_mm=resin_mm,
                                   resin_bottom=resin_bottom),
            voxel_size_mm=voxel_size, variable=variable, crop_box=crop_box, with_morphometry=morphometry,
            provenance={"command": _command_line()}, progress=update)
    save_specimen(out, spec)
    if vtp is not None:
        from bonesph.io.specimen_vtk import export_specimen_vtp

        export_specimen_vtp(vtp, spec)
    _report_specimen(spec, out)


@specimen_app.command("synthetic")
def specimen_synthetic_cmd(
    out: Path = typer.Option(..., "--out", "-o", help="Specimen file to write (.h5)."),
    like: Optional[Path] = typer.Option(None, "--like", help="Make the twin of this scan: same size and voxel, "
                                        "matched to its BV/TV, Tb.Th, Tb.Sp and MIL fabric (any format of "
                                        "'specimen from-scan'; segmented with --threshold/--window/--otsu)."),
    bv_tv: Optional[float] = typer.Option(None, "--bv-tv", help="Target bone volume fraction BV/TV [-], e.g. 0.18."),
    tb_th: Optional[float] = typer.Option(None, "--tb-th", help="Target trabecular thickness Tb.Th [mm]."),
    tb_sp: Optional[float] = typer.Option(None, "--tb-sp", help="Target trabecular separation Tb.Sp [mm]."),
    da: Optional[float] = typer.Option(None, "--da", help="Target degree of anisotropy DA = 1 - lambda_min / "
                                       "lambda_max of the MIL fabric [-] (with --specimen: the fit to BV/TV "
                                       "of 128 femoral cube images unless given; docs/synthetic.md)."),
    main_direction: tuple[float, float, float] = typer.Option((0.0, 0.0, 1.0), "--main-direction",
                                                             help="Main trabecular direction X Y Z for --da "
                                                             "(default z, the indentation axis)."),
    conn_d: Optional[float] = typer.Option(None, "--conn-d", help="Target connectivity density Conn.D [1/mm^3] "
                                           "(through the perforations' size)."),
    match_conn_d: Optional[bool] = typer.Option(None, "--match-conn-d/--no-match-conn-d", help="With --like: also "
                                                "match the scan's Conn.D [default: on with the nodal model]."),
    fabric: Optional[str] = typer.Option(None, "--fabric", help="balanced (the nodal model's default): the stretch "
                                         "that meets the MIL DA times 1.1, the DA about 0.02 above the target and "
                                         "the stiffness nearer real bone's anisotropy; mil: the twin's MIL DA "
                                         "within 0.02 of the target; stiffness (the perforated model's default): "
                                         "that stretch times 1.7, DA about 0.2 higher (docs/synthetic.md)."),
    model: Optional[str] = typer.Option(None, "--model", help="nodal (perforated sheets thickened at their "
                                        "junctions; the default with a fabric or Conn.D target), perforated (the "
                                        "earlier twins' sheets) or two-cut (the level cut of one field; the "
                                        "default otherwise)."),
    specimen: Optional[int] = typer.Option(None, "--specimen", help="Take BV/TV, Tb.Th, Tb.Sp from row N of "
                                           "specimens.csv instead."),
    specimens_csv: Optional[Path] = typer.Option(None, "--specimens-csv", help="Morphometry table for "
                                                 "--specimen (default: the study's six, shipped with bonesph)."),
    size: Optional[tuple[float, float, float]] = typer.Option(None, "--size", help="Block size X Y Z [mm]; z is "
                                                              "the indentation axis [default: 10 10 20; with "
                                                              "--like the scan's]."),
    voxel_size: Optional[float] = typer.Option(None, "--voxel-size", help="Voxel size [mm]: of the generated "
                                               f"volume (default {DEFAULT_VOXEL_MM}), or with --like the scan's "
                                               "(overrides its header)."),
    window: Optional[tuple[float, float]] = WINDOW_OPTION,
    otsu: bool = OTSU_OPTION,
    threshold: Optional[float] = THRESHOLD_OPTION,
    variable: Optional[str] = VARIABLE_OPTION,
    crop_box: Optional[tuple[int, int, int, int, int, int]] = CROP_OPTION,
    anisotropy: float = typer.Option(1.0, "--anisotropy", help="Elongation of the structure along z [-] "
                                     "(1 = isotropic; the two-cut model's knob, instead of --da)."),
    seed: int = typer.Option(0, "--seed", help="Random seed; the same seed gives the same bone, bit for bit."),
    pool: int = typer.Option(4, "--pool", help="Pooling group edge n [voxels] (4 x 0.03466 mm = the study's 0.1386 mm)."),
    fill_fraction: float = typer.Option(PoolingOptions().fill_fraction, "--fill-fraction", help="Bone fraction "
                                        "above which a group becomes a particle [-]."),
    resin_mm: float = typer.Option(PoolingOptions().resin_mm, "--resin-mm", help="Resin jacket thickness on the "
                                   "four sides [mm]."),
    resin_bottom: bool = typer.Option(PoolingOptions().resin_bottom, "--resin-bottom", help="Also put a resin layer "
                                      "under the bottom face."),
    volume_out: Optional[Path] = typer.Option(None, "--volume-out", help="Also save the voxel volume (.nrrd, uint8 "
                                              "0/255, voxel size in the header: read it back with --threshold 128)."),
    vtp: Optional[Path] = typer.Option(None, "--vtp", help="Also export the particles for ParaView (.vtp)."),
) -> None:
    """Generate synthetic trabecular bone to a target morphometry (or as the twin of a scan, --like) and turn
    it into a specimen."""
    from bonesph.io.specimen_file import save_specimen
    from bonesph.specimen.build import PoolingOptions, specimen_from_volume
    from bonesph.specimen.segmentation import Segmentation
    from bonesph.specimen.synthetic import generate

    _check_out_suffix(out)
    if volume_out is not None and volume_out.suffix.lower() != ".nrrd":
        raise InputError(f"--volume-out {volume_out}: the twin volume is written as NRRD",
                         "give a name ending in .nrrd")
    _check_segmentation_options(window, otsu, threshold)
    if like is not None:
        targets, size, voxel_size, scan = _twin_targets(like, locals())
    else:
        if any(v is not None for v in (window, threshold, variable, crop_box)) or otsu:
            raise InputError("--window/--otsu/--threshold/--variable/--crop segment a scan, but no --like was given",
                             "give --like SCAN to make its twin, or leave them out")
        targets = _synthetic_targets(locals())
        size = size or (10.0, 10.0, 20.0)
        voxel_size = DEFAULT_VOXEL_MM if voxel_size is None else voxel_size
        scan = None
    with _progress("generating bone") as update:
        result = generate(targets, size_mm=size, voxel_size_mm=voxel_size, seed=seed, progress=update, model=model,
                          fabric=fabric)
    vol = result.volume
    if volume_out is not None:
        from bonesph.io.readers import write_nrrd

        grey = vol.with_data((vol.data.astype(np.uint8) * np.uint8(255)),
                             metadata={"bonesph_synthetic": json.dumps({"targets": targets.as_dict(), "seed": seed,
                                                                       "knobs": _plain(result.knobs)})})
        write_nrrd(volume_out, grey)
    prov = {"command": _command_line(), "targets": targets.as_dict(), "seed": seed,
            "generator_knobs": _plain(result.knobs)}
    if scan is not None:
        prov["twin_of"] = scan
    with _progress("pooling voxels") as update:
        spec = specimen_from_volume(
            vol, Segmentation(lo=1, hi=1, method="binary"),
            PoolingOptions(group=pool, fill_fraction=fill_fraction, resin_mm=resin_mm, resin_bottom=resin_bottom),
            morphometry=result.measured, provenance=prov, progress=update)
    save_specimen(out, spec)
    if vtp is not None:
        from bonesph.io.specimen_vtk import export_specimen_vtp

        export_specimen_vtp(vtp, spec)
    _report_specimen(spec, out)
    if result.measured is not None and result.measured.da is not None:
        m, t = result.measured, targets
        typer.echo(f"  twin: BV/TV {m.bv_tv:.4f} (target {t.bv_tv:.4f}), Tb.Th {m.tb_th_mm:.4f} mm ({t.tb_th_mm:.4f}), "
                   f"Tb.Sp {m.tb_sp_mm:.4f} mm ({t.tb_sp_mm:.4f}), DA {m.da:.3f} ({t.da:.3f}), "
                   f"Conn.D {m.conn_d_per_mm3:.1f} /mm^3" + (f" ({t.conn_d_per_mm3:.1f})" if t.conn_d_per_mm3 else "")
                   + f", SMI {m.smi:.2f}")


def _plain(knobs: dict) -> dict:
    """The generator's knobs as JSON-ready values (inf -> None)."""
    out = {}
    for k, v in knobs.items():
        out[k] = None if isinstance(v, float) and not np.isfinite(v) else v
    return out


def _twin_targets(like: Path, opts: dict):
    """(targets, size_mm, voxel_mm, scan provenance) of the twin of a scan (--like)."""
    from bonesph.io.readers import read_volume
    from bonesph.morphometry.metrics import measure
    from bonesph.specimen.segmentation import crop, segment
    from bonesph.specimen.synthetic import targets_like

    clash = [name for name, key in (("--bv-tv", "bv_tv"), ("--tb-th", "tb_th"), ("--tb-sp", "tb_sp"),
                                    ("--specimen", "specimen"), ("--size", "size"), ("--da", "da"),
                                    ("--conn-d", "conn_d")) if opts[key] is not None]
    if clash or opts["anisotropy"] != 1.0:
        clash += ["--anisotropy"] if opts["anisotropy"] != 1.0 else []
        raise InputError(f"--like takes the targets and the size from the scan; {', '.join(clash)} cannot be "
                         "given with it", "leave them out, or drop --like and give the targets")
    vol = crop(read_volume(like, voxel_size_mm=opts["voxel_size"], variable=opts["variable"]), opts["crop_box"])
    sz, sy, sx = vol.spacing_mm
    if max(sz, sy, sx) > 1.0001 * min(sz, sy, sx):
        raise InputError(f"{vol.source}: voxels of {sx:g} x {sy:g} x {sz:g} mm are not cubic; the twin needs one "
                         "voxel size", "resample the scan to cubic voxels, or give --voxel-size to override")
    seg = _segmentation_from_options(vol, opts["window"], opts["otsu"], opts["threshold"])
    bone = segment(vol, seg)
    with _progress("measuring the scan") as update:
        update(0, 1)
        m = measure(bone.data, vol.spacing_mm, source=vol.source, architecture=True)
        update(1, 1)
    conn_d = opts["match_conn_d"] if opts["match_conn_d"] is not None else opts["model"] in (None, "nodal")
    targets = targets_like(m, conn_d=conn_d)
    voxel = float(sx)
    size = tuple(n * voxel for n in vol.shape[::-1])
    scan = {"source": vol.source, "shape_zyx": list(vol.shape), "voxel_size_mm": voxel,
            "segmentation": {"method": seg.method, "lo": seg.lo, "hi": seg.hi}, "morphometry": m.as_dict()}
    return targets, size, voxel, scan


def _synthetic_targets(opts: dict):
    """The targets of --bv-tv/--tb-th/--tb-sp or --specimen N, with --da/--conn-d/--anisotropy."""
    from bonesph.specimen.synthetic import BoneTargets, specimen_da, targets_from_specimens_csv

    if opts["match_conn_d"] is not None:
        raise InputError("--match-conn-d matches a scan's Conn.D, but no --like was given",
                         "give --conn-d VALUE instead, or --like SCAN")
    extra = {"anisotropy": opts["anisotropy"], "da": opts["da"], "main_direction": opts["main_direction"],
             "conn_d_per_mm3": opts["conn_d"]}
    if opts["specimen"] is not None:
        if any(opts[k] is not None for k in ("bv_tv", "tb_th", "tb_sp")):
            raise InputError("--specimen was given together with --bv-tv/--tb-th/--tb-sp",
                             "give either --specimen N or the three targets")
        t = targets_from_specimens_csv(opts["specimens_csv"] or default_specimens_csv(), opts["specimen"])
        if extra["da"] is None and extra["anisotropy"] == 1.0 and opts["model"] != "two-cut":
            extra["da"] = specimen_da(t.bv_tv)  # the femoral cubes' DA(BV/TV), main direction z
        return BoneTargets(bv_tv=t.bv_tv, tb_th_mm=t.tb_th_mm, tb_sp_mm=t.tb_sp_mm, **extra)
    missing = [n for n, k in (("--bv-tv", "bv_tv"), ("--tb-th", "tb_th"), ("--tb-sp", "tb_sp")) if opts[k] is None]
    if missing:
        raise InputError(f"missing target(s): {', '.join(missing)}",
                         "give --bv-tv F --tb-th MM --tb-sp MM, --specimen N, or --like SCAN")
    return BoneTargets(bv_tv=opts["bv_tv"], tb_th_mm=opts["tb_th"], tb_sp_mm=opts["tb_sp"], **extra)


@specimen_app.command("info")
def specimen_info_cmd(
    specimen: Path = typer.Argument(..., help="Specimen file (.h5)."),
    as_json: bool = typer.Option(False, "--json", help="Print one JSON object (counts, spacing [mm], bounds [mm])."),
) -> None:
    """Describe a specimen: particle count, spacing [mm], bounds [mm], particles per material."""
    from bonesph.io.specimen_file import load_specimen

    spec = load_specimen(specimen)
    if as_json:
        _print_json(spec.summary())
    else:
        _report_specimen(spec, specimen)


@specimen_app.command("export-vtp")
def specimen_export_cmd(
    specimen: Path = typer.Argument(..., help="Specimen file (.h5)."),
    out: Path = typer.Argument(..., help="ParaView file to write (.vtp)."),
) -> None:
    """Export a specimen's particles for ParaView (.vtp) with material id, volume and bone fraction."""
    from bonesph.io.specimen_file import load_specimen
    from bonesph.io.specimen_vtk import export_specimen_vtp

    export_specimen_vtp(out, load_specimen(specimen))
    typer.echo(f"wrote {out}")


def _check_segmentation_options(window, otsu: bool, threshold) -> None:
    """Refuse two ways of segmenting before any file is read."""
    from bonesph.specimen.segmentation import check_one_segmentation

    check_one_segmentation(window, otsu, threshold)


def _segmentation_from_options(vol, window, otsu: bool, threshold, density_window=None):
    """The Segmentation that --window LO HI / --density-window LO HI [mg HA/cm^3] / --otsu /
    --threshold T ask for (T: bone = value >= T)."""
    from bonesph.specimen.segmentation import native_window, resolve_segmentation

    if density_window is not None:
        if window is not None:
            raise InputError("--window and --density-window both given", "give one of them")
        window = native_window(vol, *density_window)
    return resolve_segmentation(vol, window=window, otsu=otsu, threshold=threshold)


def _write_implant(mesh, out: Path, what: str) -> None:
    from bonesph.io.atomic import atomic_path

    if out.suffix.lower() not in (".stl", ".obj", ".ply"):
        raise InputError(f"--out {out}: unknown mesh format {out.suffix or '(none)'}", "end the name in .stl, .obj "
                         "or .ply")
    with atomic_path(out) as tmp:
        mesh.export(tmp, file_type=out.suffix.lower().lstrip("."))
    typer.echo(f"{what}: {len(mesh.faces):,} triangles, volume {mesh.volume:.2f} mm^3, surface area "
               f"{mesh.area:.2f} mm^2, {mesh.bounds[1][2] - mesh.bounds[0][2]:g} mm long; wrote {out}")


@implant_app.command("screw")
def implant_screw_cmd(
    out: Path = typer.Option(..., "--out", "-o", help="Mesh file (.stl, .obj, .ply)."),
    major_diameter: float = typer.Option(6.5, "--major-diameter", help="Thread (outer) diameter [mm]."),
    minor_diameter: float = typer.Option(3.0, "--minor-diameter", help="Core (root) diameter [mm]."),
    pitch: float = typer.Option(2.75, "--pitch", help="Axial advance per turn [mm]."),
    length: float = typer.Option(20.0, "--length", help="Length, back end to tip [mm]."),
    thread: str = typer.Option("buttress", "--thread", help="buttress (3/30 deg flanks, ISO 5835 HB-like) or v "
                               "(60 deg)."),
    tip_length: Optional[float] = typer.Option(None, "--tip-length", help="Length of the tip cone [mm] (default one "
                                               "pitch)."),
) -> None:
    """A single-start cancellous bone screw (default: the AO 6.5 mm)."""
    from bonesph.implants.parametric import screw_mesh

    mesh = screw_mesh(major_diameter_mm=major_diameter, minor_diameter_mm=minor_diameter, pitch_mm=pitch,
                      length_mm=length, thread=thread, tip_length_mm=tip_length)
    _write_implant(mesh, out, f"screw {major_diameter:g} x {length:g} mm, pitch {pitch:g} mm, {thread} thread")


@implant_app.command("blade")
def implant_blade_cmd(
    out: Path = typer.Option(..., "--out", "-o", help="Mesh file (.stl, .obj, .ply)."),
    diameter: float = typer.Option(10.5, "--diameter", help="Outer diameter over the fins [mm]."),
    core_diameter: float = typer.Option(4.0, "--core-diameter", help="Core diameter [mm]."),
    fins: int = typer.Option(4, "--fins", help="Number of fins."),
    fin_width: float = typer.Option(12.0, "--fin-width", help="Angular width of each fin [deg]."),
    twist: float = typer.Option(90.0, "--twist", help="Twist of the fins over the length [deg]."),
    length: float = typer.Option(20.0, "--length", help="Length [mm]."),
) -> None:
    """A helical blade (as in proximal femoral nails)."""
    from bonesph.implants.parametric import blade_mesh

    mesh = blade_mesh(diameter_mm=diameter, core_diameter_mm=core_diameter, fins=fins, fin_width_deg=fin_width,
                      twist_deg=twist, length_mm=length)
    _write_implant(mesh, out, f"blade {diameter:g} x {length:g} mm, {fins} fins twisted {twist:g} deg")


@implant_app.command("rod")
def implant_rod_cmd(
    out: Path = typer.Option(..., "--out", "-o", help="Mesh file (.stl, .obj, .ply)."),
    tip: str = typer.Option("flat", "--tip", help="flat or cone."),
    diameter: float = typer.Option(5.0, "--diameter", help="Diameter [mm]."),
    length: float = typer.Option(20.0, "--length", help="Length [mm]."),
    vertex_angle: float = typer.Option(55.0, "--vertex-angle", help="Full included angle of the cone [deg]."),
) -> None:
    """The study's rod, flat or conical (the mesh twin of the analytic indenters)."""
    from bonesph.implants.parametric import rod_mesh

    mesh = rod_mesh(tip=tip, diameter_mm=diameter, length_mm=length, vertex_angle_deg=vertex_angle)
    _write_implant(mesh, out, f"rod {diameter:g} x {length:g} mm, {tip} tip")


@app.command("morphometry")
def morphometry_cmd(
    volume: Path = typer.Argument(..., help="Volume file or slice folder (binary, or greyscale with "
                                  "--window/--otsu/--threshold)."),
    as_json: bool = typer.Option(False, "--json", help="Print one JSON object: bv_tv [-], tb_th_mm, tb_sp_mm, "
                                 "tb_n_per_mm, da [-], fabric_eigenvalues [-] (sum 1, ascending), "
                                 "fabric_eigenvectors (one unit vector (x, y, z) per row, in the order of "
                                 "the eigenvalues: row 0 = the main direction, longest mean intercept), "
                                 "conn_d_per_mm3 [1/mm^3], smi [-]."),
    window: Optional[tuple[float, float]] = WINDOW_OPTION,
    otsu: bool = OTSU_OPTION,
    threshold: Optional[float] = THRESHOLD_OPTION,
    density_window: Optional[tuple[float, float]] = DENSITY_WINDOW_OPTION,
    architecture: bool = typer.Option(True, "--architecture/--no-architecture", help="Also measure the fabric "
                                      "(DA), Conn.D and SMI."),
    voxel_size: Optional[float] = VOXEL_OPTION,
    variable: Optional[str] = VARIABLE_OPTION,
    crop_box: Optional[tuple[int, int, int, int, int, int]] = CROP_OPTION,
) -> None:
    """BV/TV, Tb.Th and Tb.Sp (maximal spheres, Hildebrand & Ruegsegger 1997) and Tb.N, in mm; the MIL
    fabric and DA (Harrigan & Mann 1984, DA as BoneJ), Conn.D (Odgaard & Gundersen 1993) and SMI."""
    from bonesph.io.readers import read_volume
    from bonesph.morphometry.metrics import measure
    from bonesph.specimen.segmentation import crop, segment

    _check_segmentation_options(window or density_window, otsu, threshold)
    vol = crop(read_volume(volume, voxel_size_mm=voxel_size, variable=variable), crop_box)
    seg = _segmentation_from_options(vol, window, otsu, threshold, density_window)
    label = "morphometry (Tb.Th, Tb.Sp, fabric, Conn.D, SMI)" if architecture else "morphometry (Tb.Th, Tb.Sp)"
    with _progress(label) as update:
        m = measure(segment(vol, seg).data, vol.spacing_mm, source=vol.source, architecture=architecture,
                    progress=update)
    if as_json:
        _print_json(m.as_dict())
        return
    typer.echo(f"{vol.source}  ({vol.shape[2]} x {vol.shape[1]} x {vol.shape[0]} voxels x y z, "
               f"voxel {vol.spacing_mm[0]:.5g} mm)")
    typer.echo(f"  BV/TV  {m.bv_tv * 100:8.2f} %")
    typer.echo(f"  Tb.Th  {m.tb_th_mm:8.4f} mm")
    typer.echo(f"  Tb.Sp  {m.tb_sp_mm:8.4f} mm")
    typer.echo(f"  Tb.N   {m.tb_n_per_mm:8.4f} /mm  (BV/TV / Tb.Th)")
    if m.da is None:
        return
    typer.echo(f"  DA     {m.da:8.4f}     (1 - lambda_min / lambda_max, MIL fabric)")
    for value, vec in zip(m.fabric_eigenvalues, m.fabric_eigenvectors):
        typer.echo(f"         lambda {value:6.4f}  along x y z ({vec[0]:+.3f}, {vec[1]:+.3f}, {vec[2]:+.3f})")
    typer.echo(f"  Conn.D {m.conn_d_per_mm3:8.3f} /mm^3  (edge-corrected Euler characteristic)")
    typer.echo(f"  SMI    {m.smi:8.3f}     (0 plates, 3 rods, 4 spheres)")


@app.command("stiffness")
def stiffness_cmd(
    volume: Path = typer.Argument(..., help="Bone sample: any scan format of 'specimen from-scan' "
                                  "(greyscale with --window/--otsu/--threshold, or binary)."),
    window: Optional[tuple[float, float]] = WINDOW_OPTION,
    otsu: bool = OTSU_OPTION,
    threshold: Optional[float] = THRESHOLD_OPTION,
    density_window: Optional[tuple[float, float]] = DENSITY_WINDOW_OPTION,
    pool: int = typer.Option(STIFFNESS_DEFAULTS.pool, "--pool", help="Pooling group edge n [voxels]; particle "
                             "spacing = n x voxel."),
    pooling: str = typer.Option(STIFFNESS_DEFAULTS.pooling, "--pooling", help="partial: groups with bone fraction "
                                "phi > fill become particles with modulus phi E (default); study: the indentation "
                                "study's full-modulus rule."),
    fill_fraction: Optional[float] = typer.Option(
        STIFFNESS_DEFAULTS.fill_fraction, "--fill-fraction", help="Bone fraction a group needs to become a particle "
        "[-] (" + ", ".join(f"{rule} {fill:g}" for rule, fill in DEFAULT_FILL.items()) + ")."),
    bc: str = typer.Option(STIFFNESS_DEFAULTS.bc, "--bc", help="kubc: kinematic uniform on all faces, six load "
                           "cases; periodic: periodic fluctuations (faces joined to the opposite ones); mixed: normal "
                           "displacement on two faces, lateral faces free, three normal cases."),
    nu: float = typer.Option(STIFFNESS_DEFAULTS.nu, "--nu", help="Tissue Poisson's ratio [-]."),
    correction: bool = typer.Option(STIFFNESS_DEFAULTS.kernel_correction, "--correction/--no-correction",
                                    help="Kernel-gradient correction."),
    rtol: float = typer.Option(STIFFNESS_DEFAULTS.rtol, "--rtol", help="CG tolerance on the relative residual "
                               "(1e-3: C within 0.5 % of converged, from above; 1e-4: 0.05 %, twice the time)."),
    min_singular: float = typer.Option(STIFFNESS_DEFAULTS.correction_min_singular, "--min-singular",
                                       help="Correction regularisation s_min (the solver's default; 0 = exact "
                                       "inverses)."),
    correction_order: int = typer.Option(STIFFNESS_DEFAULTS.correction_order, "--correction-order",
                                         help="Kernel correction order: 2 (quadratic "
                                         "fields exact, right in bending, the default here: nearest the published "
                                         "micro-FE on 127 femoral cubes) or 1 (linear fields exact, the "
                                         "indentation solver's default; docs/stiffness.md)."),
    voxel_size: Optional[float] = VOXEL_OPTION,
    variable: Optional[str] = VARIABLE_OPTION,
    crop_box: Optional[tuple[int, int, int, int, int, int]] = CROP_OPTION,
    as_json: bool = typer.Option(False, "--json", help="Print one JSON object: bv_tv, C (6x6), E_apparent, ..."),
    out: Optional[Path] = typer.Option(None, "--out", "-o", help="Folder for stiffness.json and stiffness.csv."),
) -> None:
    """Apparent elastic stiffness of a bone sample (6x6 Voigt / tissue modulus, and E along x, y, z)."""
    from bonesph.homogenization.sample import stiffness_of_volume
    from bonesph.io.readers import read_volume
    from bonesph.specimen.segmentation import crop

    _check_segmentation_options(window or density_window, otsu, threshold)
    if out is not None and out.exists() and (out / "stiffness.json").exists():
        raise InputError(f"{out} already holds stiffness.json", "choose another --out folder or remove it")
    vol = crop(read_volume(volume, voxel_size_mm=voxel_size, variable=variable), crop_box)
    seg = _segmentation_from_options(vol, window, otsu, threshold, density_window)
    with _progress("apparent stiffness") as update:
        res, prov = stiffness_of_volume(vol, seg, pool=pool, pooling=pooling, fill_fraction=fill_fraction, bc=bc,
                                        nu=nu, kernel_correction=correction, min_singular=min_singular,
                                        correction_order=correction_order, rtol=rtol,
                                        progress=update)
    doc = {**res.as_dict(), "sample": prov, "command": _command_line()}
    doc["bv_tv_particles"] = res.bv_tv
    doc["bv_tv"] = prov["bv_tv_voxels"]  # the sample's own BV/TV (segmented voxels)
    if out is not None:
        from bonesph.homogenization.report import write_stiffness

        write_stiffness(out, doc)
    if as_json:
        _print_json(doc)
        return
    E = res.E_apparent
    typer.echo(f"{vol.source}: BV/TV {100 * prov['bv_tv_voxels']:.2f} % (voxels), {res.particles} particles "
               f"({res.load_bearing} load-bearing), {bc}, {res.seconds['total']:.1f} s")
    if bc != "mixed":
        typer.echo("apparent stiffness C / E_tissue (Voigt 11 22 33 23 13 12, engineering shear):")
        for row in res.C:
            typer.echo("  " + " ".join(f"{v:9.5f}" for v in row))
    typer.echo(f"E_apparent / E_tissue:  x {E[0]:.5f}  y {E[1]:.5f}  z {E[2]:.5f}")
    for note in res.notes:
        typer.echo(f"note: {note}")
    if out is not None:
        typer.echo(f"written: {out / 'stiffness.json'}, {out / 'stiffness.csv'}")


@app.command("verify")
def verify_cmd(
    quick: bool = typer.Option(False, "--quick", help="Coarse resolutions: all cases in a few minutes on 2 cores."),
    as_json: bool = typer.Option(False, "--json", help='Print one JSON object {"cases": [{"name", "measured", '
                                 '"reference", "rel_error", "tolerance", "passed"}...]}.'),
    case: Optional[list[str]] = typer.Option(None, "--case", help="Run only this case (repeatable): kernel, "
                                             "p_wave, uniaxial_strain_plastic, friction, flat_punch, cone, "
                                             "energy_balance, oscillating_plate, softened_law."),
    device: str = typer.Option("cpu", "--device", help="cpu or cuda (the same physics functions on the GPU)."),
) -> None:
    """Check the solver against analytic solutions, conservation laws and an FE reference."""
    from bonesph.verification.framework import format_table, run_cases

    def say(name):
        typer.echo(f"[bonesph] verify: {name}", err=True)

    results = run_cases(list(case) if case else None, quick=quick, device=device, progress=say)
    if as_json:
        _print_json({"cases": [r.as_dict() for r in results]})
    else:
        typer.echo(format_table(results))
    if not all(r.passed for r in results):
        raise typer.Exit(1)


@app.command("run")
def run_cmd(
    case: Optional[Path] = typer.Argument(None, help="Case file (TOML). `bonesph run --example flat > case.toml` "
                                          "writes a commented one."),
    out: Optional[Path] = typer.Option(None, "--out", "-o", help="Run folder (default: <case name>-run beside "
                                       "the case file)."),
    device: str = typer.Option("cpu", "--device", help="cpu or cuda (the same physics functions on a GPU)."),
    resume: bool = typer.Option(False, "--resume", help="Continue the unfinished run in --out from its last "
                                "checkpoint (same case)."),
    example: Optional[str] = typer.Option(None, "--example", help="'flat' or 'cone': print a commented example "
                                          "case (the study's settings) and exit; 'screw' or 'screw-quick': write a "
                                          "6.5 mm screw and its case into --out and run it (insertion, pull-out)."),
) -> None:
    """Indent a specimen with a rigid rod and record force, energies, snapshots, density maps [mm, N, MPa, s]."""
    from bonesph.experiment.case import example_case, load_case
    from bonesph.experiment.run import RunInterrupted, run_case
    from bonesph.sph.solver import SolverError

    if example is not None and example.startswith("screw"):  # a runnable example: mesh + case, then the run
        from bonesph.experiment.screw_example import write_screw_example

        out = out if out is not None else Path(f"{example}-run")
        case = write_screw_example(example, out)
        folder = out
        typer.echo(f"--example {example}: wrote {folder}/implant.stl and {case.name}; running it there")
    elif example is not None:
        typer.echo(example_case(example), nl=False)
        return
    if case is None:
        raise InputError("no case file given", "bonesph run CASE.toml (write one with `bonesph run --example flat`)")
    c = load_case(case)
    folder = out if out is not None else case.resolve().parent / f"{c.name}-run"
    try:
        summary = run_case(c, folder, device=device, resume=resume, echo=typer.echo, command=_command_line())
    except RunInterrupted as exc:
        typer.echo(f"interrupted: {exc}; the results so far are in {folder} "
                   f"(bonesph run {case} --out {folder} --resume)", err=True)
        raise typer.Exit(130)
    except SolverError as exc:
        typer.echo(f"error: the simulation stopped: {exc}\n  the results up to here are in {folder}; run.json "
                   "records the failure", err=True)
        raise typer.Exit(1)
    _report_run(summary, folder)


def _report_run(summary: dict, folder: Path) -> None:
    proc = summary["processed_curve"]
    typer.echo(f"{summary['name']}: {summary['particles']} particles, {summary['steps']} steps in "
               f"{summary['wall_s']:.0f} s ({summary['steps_per_s']:.0f} steps/s)")
    if "phases" in summary:
        for k, label in (("peak_insertion_torque_nmm", "peak insertion torque {:.1f} N mm"),
                         ("peak_push_in_force_n", "peak push-in force {:.1f} N"),
                         ("peak_pullout_force_n", "peak pull-out force {:.1f} N")):
            if summary.get(k) is not None:
                typer.echo("  " + label.format(summary[k]))
        for c in summary.get("cycles", []):
            typer.echo(f"  cycle {c['cycle']}: load ends at {c.get('load_end_depth_mm', float('nan')):.3f} mm, "
                       f"{c.get('load_end_force_n', float('nan')):.1f} N; unload ends at "
                       f"{c.get('residual_depth_mm', float('nan')):.3f} mm")
        typer.echo(f"  wrote {folder}/ (phases.png: force and torque through the phases)")
        return
    if proc["zero_at_displacement_mm"] is None:
        typer.echo(f"  the force never reached {proc['zero_force_n']:g} N (peak {proc['peak_force_n']:.3g} N): no "
                   "re-zeroed curve")
    else:
        pts = ", ".join(f"{p['displacement_mm']:g} mm {p['force_n']:.1f} N" for p in proc["forces_at_mm"])
        typer.echo(f"  re-zeroed at {proc['zero_at_displacement_mm']:.3f} mm; force at {pts or '(none yet)'}")
        typer.echo(f"  peak {proc['peak_force_n']:.1f} N at {proc['peak_at_displacement_mm']:.2f} mm")
    fom = summary["compaction"]["final"]
    if fom:
        typer.echo(f"  compaction: gain ahead of the tip {fom['ahead_gain']:+.3f}, at the side {fom['side_gain']:+.3f}"
                   f" (bolus index {fom['bolus_index']:+.2f})")
    q = summary["quasi_static"]
    later = q.get("ke_over_ie_max_from_1mm")
    typer.echo(f"  kinetic / internal energy: max {100 * q['ke_over_ie_max']:.2f} %"
               + (f", {100 * later:.2f} % from 1 mm past the re-zeroing" if later is not None else "")
               + f" (limit {100 * q['kinetic_limit']:g} %; {q['samples_over_limit']} of {q['samples_checked']} "
               "samples over)")
    typer.echo(f"  wrote {folder}/")


export_app = typer.Typer(help="A case's model as an input deck of another code, for cross-checks (what carries "
                                "over: bonesph/io/decks.py, README).")
app.add_typer(export_app, name="export")


def _export_experiment(case: Path):
    from bonesph.experiment.assemble import build_experiment, build_specimen, precheck
    from bonesph.experiment.case import load_case

    c = load_case(case)
    precheck(c)
    with _progress("building the specimen") as cb:
        spec = build_specimen(c, progress=cb)
    return c, build_experiment(c, spec)


@export_app.command("abaqus")
def export_abaqus_cmd(
    case: Path = typer.Argument(..., help="Case file (TOML)."),
    out: Path = typer.Option(..., "--out", "-o", help="The ABAQUS/Explicit input deck (.inp)."),
) -> None:
    """ABAQUS/Explicit deck: PC3D particles, the bone's softened law as a plastic table, the rigid indenter."""
    from bonesph.io.decks import write_abaqus

    c, exp = _export_experiment(case)
    r = write_abaqus(c, exp, out)
    typer.echo(f"{c.name}: {r['particles']:,} PC3D particles in {len(r['sections'])} sections, total volume "
               f"{r['total_volume_mm3']:.4g} mm^3, {r['fixed']:,} fixed; step {r['step_time_s']:.4g} s for "
               f"{r['travel_mm']:.3g} mm; wrote {out}")


@export_app.command("lammps")
def export_lammps_cmd(
    case: Path = typer.Argument(..., help="Case file (TOML)."),
    out: Path = typer.Option(..., "--out", "-o", help="Folder for particles.data, in.bonesph and implant.stl."),
) -> None:
    """LAMMPS SMD (TLSPH) data file and input deck, the implant as a triangulated wall."""
    from bonesph.io.decks import write_lammps

    c, exp = _export_experiment(case)
    r = write_lammps(c, exp, out)
    typer.echo(f"{c.name}: {r['particles']:,} bone particles ({r['fixed']:,} fixed), implant "
               f"{r['implant_triangles']:,} triangles; wrote {out}/ (run: cd {out} && lmp -in in.bonesph)")
    if r["left_out_particles"]:
        typer.echo(f"  note: {r['left_out_particles']:,} resin particles are left out (TLSPH bonds one material; "
                   "see bonesph/io/decks.py)")


@app.command("compress")
def compress_cmd(
    case: Path = typer.Argument(..., help="Case file (TOML): its specimen, bone material (or material file), fill "
                                "rule and solver settings."),
    out: Optional[Path] = typer.Option(None, "--out", "-o", help="Folder for stress_strain.csv/.png and "
                                       "compression.json (default: <case name>-compression beside the case)."),
    size_mm: float = typer.Option(5.0, "--size", help="Edge of the central cube that is compressed [mm]."),
    strain: float = typer.Option(0.03, "--strain", help="Final platen strain [-]."),
    confined: bool = typer.Option(False, "--confined", help="Hold the four side faces on rigid frictionless walls "
                                  "(uniaxial strain: confined compression, as under an indenter)."),
) -> None:
    """Compress a central cube of the case's bone between frictionless platens: apparent modulus, 0.2 % offset
    yield stress and strain, ultimate stress [MPa] (the physical-sense check of a calibrated model)."""
    from bonesph.experiment.assemble import build_specimen
    from bonesph.experiment.case import load_case
    from bonesph.experiment.compression import compress_cube, write_compression

    c = load_case(case)
    folder = out if out is not None else case.resolve().parent / f"{c.name}-compression"
    with _progress("specimen") as bar:
        spec = build_specimen(c, progress=bar, command=_command_line())
    with _progress("compression") as bar:
        res = compress_cube(c, spec, size_mm=size_mm, strain_end=strain, confined=confined, progress=bar)
    write_compression(folder, res, title=f"{c.name}: {size_mm:g} mm cube{', confined' if confined else ''}")
    typer.echo(f"{c.name}: {res.particles} particles, {res.steps} steps in {res.seconds:.0f} s; BV/TV {res.bv_tv:.3f}")
    typer.echo(f"  E_app {res.modulus_mpa:.1f} MPa; yield {res.yield_stress_mpa:.3g} MPa at "
               f"{100 * res.yield_strain:.3g} % strain (0.2 % offset); ultimate {res.ultimate_stress_mpa:.3g} MPa")
    for note in res.notes:
        typer.echo(f"  note: {note}")
    typer.echo(f"  wrote {folder}/")


@app.command("stats")
def stats_cmd(
    measured: Path = typer.Argument(..., help="Measured forces: CSV specimen, tip, displacement_mm, force_N [N]."),
    predicted: Path = typer.Argument(..., help="Predicted forces, same format (e.g. a study's predicted_forces.csv)."),
    as_json: bool = typer.Option(False, "--json", help="Print one JSON object (n, ccc, ccc_ci95, pearson_r, c_b, "
                                 "ba_bias, ba_loa95, cr, mape_percent, spearman_by_mm)."),
    report: Optional[Path] = typer.Option(None, "--report", help="Write the plots and an HTML report to this folder."),
    specimens: Optional[Path] = typer.Option(None, "--specimens", help="specimens.csv with BV/TV per specimen, for "
                                             "Spearman's rho of the pooled forces against BV/TV at each mm."),
) -> None:
    """Agreement of predicted with measured forces: Lin's CCC, Pearson r, C_b, Bland-Altman, CR, MAPE [N]."""
    from bonesph.analysis.agreement import agreement, bv_tv_from_specimens_csv, read_forces

    m, p = read_forces(measured), read_forces(predicted)
    bv = bv_tv_from_specimens_csv(specimens) if specimens is not None else None
    res = agreement(m, p, bv_tv=bv)
    if report is not None:
        from bonesph.analysis.report import write_report

        write_report(report, res, m, p)
    if as_json:
        _print_json({k: v for k, v in res.items() if k != "pairs"})
        return
    typer.echo(f"matched pairs: {res['n']}")
    typer.echo(f"Lin's CCC {res['ccc']:.4f} (95 % CI {res['ccc_ci95'][0]:.4f} - {res['ccc_ci95'][1]:.4f}), "
               f"Pearson r {res['pearson_r']:.4f}, C_b {res['c_b']:.4f}")
    typer.echo(f"Bland-Altman (predicted - measured): bias {res['ba_bias']:.2f} N, limits of agreement "
               f"{res['ba_loa95'][0]:.2f} to {res['ba_loa95'][1]:.2f} N, CR {res['cr']:.2f} N")
    typer.echo(f"mean absolute percentage error {res['mape_percent']:.1f} %")
    for e in res["spearman_by_mm"]:
        rho = "-" if e["rho"] is None else f"{e['rho']:+.3f} (p {e['p']:.3g})"
        typer.echo(f"  {e['displacement_mm']:g} mm: Spearman rho vs BV/TV {rho}, n {e['n']}")
    if report is not None:
        typer.echo(f"report: {report / 'report.html'}")
        if (report / "report.png").is_file():
            typer.echo(f"screenshot: {report / 'report.png'}")


@app.command("study")
def study_cmd(
    study: Path = typer.Argument(..., help="Study file (TOML): [study], [base] case keys, optional [[cases]]."),
    out: Optional[Path] = typer.Option(None, "--out", "-o", help="Study folder (default: <study name>-study)."),
    scheduler: Optional[str] = typer.Option(None, "--scheduler", help="Dask scheduler address (tcp://host:8786); "
                                            "default: a local cluster, one worker per core."),
    device: str = typer.Option("cpu", "--device", help="cpu or cuda."),
    workers: Optional[int] = typer.Option(None, "--workers", help="Local cluster size (default: one per core); "
                                          "each worker runs one case at a time on cores // workers threads."),
    collect_only: bool = typer.Option(False, "--collect-only", help="Run nothing: write predicted_forces.csv, "
                                      "the bands and the report from the cases already complete in --out."),
) -> None:
    """Run a set of indentation cases through Dask; write predicted_forces.csv and the statistics report [N, mm]."""
    from bonesph.experiment.study import dask_client, load_study, run_study

    data = load_study(study)
    folder = out if out is not None else study.resolve().parent / f"{data.get('name', 'study')}-study"
    if collect_only:
        res = run_study(data, folder, echo=typer.echo, collect_only=True)
    else:
        client = dask_client(scheduler, n_workers=workers)
        try:
            res = run_study(data, folder, device=device, echo=typer.echo, client=client)
        finally:
            client.close()
    failed = [] if collect_only else [n for n, c in res["cases"].items() if c["status"] != "complete"]
    st = res.get("statistics")
    if st and "ccc" in st:
        typer.echo(f"statistics: n {st['n']}, CCC {st['ccc']:.3f}, Pearson r {st['pearson_r']:.3f}, "
                   f"MAPE {st['mape_percent']:.1f} %")
    typer.echo(f"wrote {folder}/predicted_forces.csv")
    if failed:
        raise typer.Exit(1)


@app.command("calibrate")
def calibrate_cmd(
    study: Path = typer.Argument(..., help="Study file (TOML) naming the calibration specimens' cases."),
    measured: Path = typer.Option(..., "--measured", help="Measured forces CSV (specimen, tip, displacement_mm, "
                                  "force_N); the study's specimens found in it are fitted."),
    fit: str = typer.Option("E,f_y,eps_f,f_r", "--fit", help="Parameters to fit, comma-separated: E, f_y, eps_f, "
                            "f_r (modulus, yield stress [MPa], fracture strain, residual stress [MPa])."),
    out: Optional[Path] = typer.Option(None, "--out", "-o", help="Calibration folder (default: <study>-calibration)."),
    max_iterations: int = typer.Option(4, "--max-iterations", help="Pattern-search iterations after the first trial."),
    scheduler: Optional[str] = typer.Option(None, "--scheduler", help="Dask scheduler address; default local cluster."),
) -> None:
    """Fit the bone's material parameters to measured forces (parallel pattern search through Dask)."""
    from bonesph.experiment.calibrate import calibrate
    from bonesph.experiment.study import load_study

    data = load_study(study)
    folder = out if out is not None else study.resolve().parent / f"{data.get('name', 'study')}-calibration"
    res = calibrate(data, measured, folder, fit=[f.strip() for f in fit.split(",") if f.strip()],
                    scheduler=scheduler, max_iterations=max_iterations, echo=typer.echo)
    p = res["parameters"]
    typer.echo(f"fitted after {res['trials']} trials: " + ", ".join(f"{k} {v:.4g}" for k, v in p.items())
               + f"; mean force error {res['mape_percent']:.1f} % (study criterion 20 %)")
    typer.echo(f"wrote {folder}/fitted_material.toml, trials.csv, convergence.png")


@app.command("demo")
def demo_cmd(
    out: Path = typer.Option(Path("bonesph-demo"), "--out", "-o", help="Folder for the demo's results."),
    device: str = typer.Option("cpu", "--device", help="cpu or cuda."),
    scale: float = typer.Option(0.4, "--scale", help="Length scale relative to the study [-]: block, rods, depth "
                                "and re-zeroing force; from 0.23 (a 2.3 x 2.3 x 4.6 mm block, the smallest that "
                                "holds three trabecular cells) to 1 (the study's size: hours)."),
    depth: Optional[float] = typer.Option(None, "--depth", help="Indentation depth [mm] (default 10 x scale; "
                                          "--scale 0.23 --depth 0.2 takes about a minute)."),
    seed: int = typer.Option(0, "--seed", help="Random seed of the synthetic bone."),
) -> None:
    """The built-in default case: the study's experiment scaled by 0.4 (a synthetic 4 x 4 x 8 mm block like
    specimen 1, 2 mm flat and 55-degree conical rods, 4 mm deep), both tips, compared [mm, N]."""
    from bonesph.experiment.demo import run_demo

    run_demo(out, echo=typer.echo, device=device, scale=scale, depth_mm=depth, seed=seed)


def default_specimens_csv() -> Path:
    """The study's morphometry table, shipped with the package (bonesph/data)."""
    from bonesph.data import specimens_csv

    return specimens_csv()


def _check_out_suffix(out: Path) -> None:
    if out.suffix.lower() not in (".h5", ".hdf5"):
        raise InputError(f"--out {out}: specimen files are HDF5", "give a file name ending in .h5")


def _report_specimen(spec, path) -> None:
    s = spec.summary()
    per = ", ".join(f"{k} {v}" for k, v in s["particles_per_material"].items())
    lo, hi = s["bounds_mm"]
    typer.echo(f"{path}: {s['particle_count']} particles ({per}), spacing {spec.spacing_mm[0]:.5g} mm")
    typer.echo("  bounds [mm]: x {:.3f}..{:.3f}  y {:.3f}..{:.3f}  z {:.3f}..{:.3f}".format(
        lo[0], hi[0], lo[1], hi[1], lo[2], hi[2]))
    morph = spec.provenance.get("morphometry")
    if morph:
        typer.echo("  morphometry: BV/TV {:.2f} %, Tb.Th {:.4f} mm, Tb.Sp {:.4f} mm, Tb.N {:.3f} /mm".format(
            morph["bv_tv"] * 100, morph["tb_th_mm"], morph["tb_sp_mm"], morph["tb_n_per_mm"]))


def main() -> None:
    """Entry point: run the app, turning InputError into a message and exit code 2."""
    try:
        rc = app(standalone_mode=False)
        if isinstance(rc, int) and rc != 0:
            sys.exit(rc)
    except InputError as exc:
        typer.echo(f"error: {exc.problem}", err=True)
        if exc.fix:
            typer.echo(f"  fix: {exc.fix}", err=True)
        sys.exit(EXIT_INPUT_ERROR)
    except KeyboardInterrupt:
        typer.echo("interrupted: nothing half-written was left behind", err=True)
        sys.exit(130)
    except Exception as exc:  # click's own usage errors
        try:  # typer >= 0.20 carries its own copy of click
            from typer._click.exceptions import ClickException
        except ImportError:
            from click.exceptions import ClickException
        if isinstance(exc, ClickException):
            exc.show()
            sys.exit(exc.exit_code)
        if isinstance(exc, typer.Exit):
            sys.exit(exc.exit_code)
        if isinstance(exc, typer.Abort):
            sys.exit(130)
        raise


if __name__ == "__main__":
    main()

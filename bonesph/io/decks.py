"""A run's model written as an input deck of another code, for cross-checks: ABAQUS/Explicit
(:func:`write_abaqus`, the reference study's code) and LAMMPS SMD (:func:`write_lammps`,
the speed peer). Both read the same frozen model bonesph would run (the experiment the
case assembles), in bonesph's units, mm - N - s - t (MPa, t/mm^3): one consistent unit
set for either code, nothing is converted.

What carries over, and what does not (also in the README):

ABAQUS/Explicit
    - every particle as a PC3D element on its own node, one ``*SOLID SECTION`` per
      material and particle volume V with the characteristic length L = V^(1/3) / 2
      (ABAQUS takes the particle volume as a cube of side 2 L);
    - the bone's softened law as ``*ELASTIC`` + ``*PLASTIC`` (flow stress against
      equivalent plastic strain: bonesph's hardening table, softening included; von
      Mises, isotropic, as bonesph's radial return); the resin elastic (or perfectly
      plastic); each material's density as the model has it (the resin's includes its
      mass scaling: inertia only);
    - the indenter as a rigid body: an analytical surface of revolution (the flat and
      conical rods: their (r, h) profile) or, for a meshed implant, R3D3 facets; its
      reference node driven along the axis by ``*BOUNDARY, TYPE=VELOCITY`` with a smooth
      step amplitude over the ramp, then constant to the run's travel; penalty contact
      with Coulomb friction (the case's mu) between the particles (a node-based surface)
      and the indenter;
    - the fixed bottom (ENCASTRE on its particles' translations) and the rigid-wall
      jacket's rollers (the normal velocity component held);
    - history output of the indenter's reaction force and displacement along z.
    Not carried: the kernel correction (bonesph's Randles-Libersky correction, first or
    second order; ABAQUS's default formulation is zero-order complete and its own
    normalised option differs), the partial-volume stress scale (one section and
    material per particle would be needed), bonesph's artificial viscosity and stress
    parameters and its penalty stiffness (ABAQUS chooses its own), the mass-proportional
    damping, turning and phased motion (only the plain push is written; a case with
    phases is refused), and a tilted axis.

LAMMPS SMD (TLSPH)
    - a data file (``atom_style smd``: id, type, molecule, volume, mass, kernel
      diameter, contact radius, reference and current x, y, z) with one atom type per material, and an input
      deck: ``pair_style smd/tlsph`` with the bone as ``*STRENGTH_LINEAR_PLASTIC`` (the
      yield stress and the first segment's hardening slope, negative for softening) and
      ``*EOS_LINEAR``, the resin linear elastic; the indenter as a triangulated surface
      (``implant.stl``; an analytic rod meshed first) moved by ``fix smd/move_tri_surf``
      at the run's speed and touching the particles through ``pair_style
      smd/tri_surface``; the fixed bottom by ``fix smd/setvel 0 0 0``.
    Not carried: the resin jacket (TLSPH stops when particles of two types are
    neighbours: the bone alone is written), the softened law past its first segment
    (TLSPH's linear plastic softens without a floor), the kernel correction (TLSPH is total-Lagrangian and
    corrected in its own way), friction (smd/tri_surface is frictionless), the rollers
    of the wall jacket, partial volume, phases and turning. LAMMPS SMD's triangle walls
    are a known weak point for quasi-static contact (issue 18's text).
"""

from __future__ import annotations

from collections import defaultdict
from pathlib import Path

import numpy as np

from bonesph import __version__
from bonesph.errors import InputError
from bonesph.io.atomic import atomic_path

__all__ = ["write_abaqus", "write_lammps", "read_abaqus_summary", "characteristic_length"]

#: ABAQUS node and element ids of the indenter's reference node and facets start here
_REF_NODE_OFFSET = 10


def characteristic_length(volume_mm3: np.ndarray) -> np.ndarray:
    """ABAQUS's PC3D characteristic length: the particle volume is a cube of side 2 L."""
    return 0.5 * np.cbrt(np.asarray(volume_mm3, dtype=np.float64))


def _refuse_unexportable(case, exp, what: str) -> None:
    lo = case.loading
    if lo.phases:
        raise InputError(f"{what}: the case moves the implant in phases; the export writes the plain push only",
                         "export a copy of the case without [[loading.phases]]")
    if case.indenter.tilt_deg:
        raise InputError(f"{what}: the implant's axis is tilted; the export writes the +z axis only",
                         "export a copy of the case with indenter.tilt_deg = 0")


def _lines(values, per_line: int = 8) -> list[str]:
    return [", ".join(values[k:k + per_line]) for k in range(0, len(values), per_line)]


def _set_lines(ids: np.ndarray) -> list[str]:
    return _lines([str(int(i)) for i in ids], 16)


def write_abaqus(case, exp, out: Path) -> dict:
    """The ABAQUS/Explicit deck of the assembled experiment ``exp`` of ``case`` (module
    docstring) into ``out`` (.inp); returns what was written (counts, volumes)."""
    _refuse_unexportable(case, exp, "export abaqus")
    m = exp.model
    lo = m.loading
    out = Path(out)
    if out.suffix.lower() != ".inp":
        raise InputError(f"--out {out}: an ABAQUS input deck ends in .inp", "give --out model.inp")
    node = np.arange(1, m.n + 1)
    t: list[str] = [
        "*HEADING",
        f"bonesph {__version__}: case {case.name}, {m.n} SPH particles; units mm, N, s, t (MPa, t/mm^3)",
        "** written by `bonesph export abaqus`; what carries over and what does not: bonesph/io/decks.py",
        "*NODE, NSET=PARTICLES",
    ]
    t += [f"{i}, {x:.9g}, {y:.9g}, {z:.9g}" for i, (x, y, z) in zip(node, m.x0)]
    # one element set per material and particle volume
    groups: dict[tuple[str, float], list[int]] = defaultdict(list)
    vol = np.asarray(m.volume0, dtype=np.float64)
    for b in m.materials:
        for i in b.idx:
            groups[(b.name, float(np.round(vol[i], 15)))].append(int(i))
    sections = []
    for k, ((name, v), idx) in enumerate(sorted(groups.items())):
        es = f"{name.upper()}_V{k + 1}"
        t.append(f"*ELEMENT, TYPE=PC3D, ELSET={es}")
        t += [f"{i + 1}, {i + 1}" for i in idx]
        t.append(f"*SOLID SECTION, ELSET={es}, MATERIAL={name.upper()}")
        L = float(characteristic_length(v))
        t.append(f"{L:.9g}")
        sections.append({"elset": es, "material": name, "volume_mm3": v, "particles": len(idx),
                         "characteristic_length_mm": L})
    for b in m.materials:
        p = b.params
        t += [f"*MATERIAL, NAME={b.name.upper()}", "*DENSITY", f"{p.density_t_per_mm3:.9g}", "*ELASTIC",
              f"{p.youngs_modulus_mpa:.9g}, {p.poisson_ratio:.9g}"]
        if hasattr(p, "hardening_table"):
            k, s = p.hardening_table
            t.append("*PLASTIC")
            t += [f"{si:.9g}, {ki:.9g}" for ki, si in zip(k, s)]
        elif getattr(p, "yield_stress_mpa", None):
            t += ["*PLASTIC", f"{p.yield_stress_mpa:.9g}, 0."]
    fixed = np.asarray(lo.fixed, dtype=np.int64)
    if fixed.size:
        t.append("*NSET, NSET=FIXED")
        t += _set_lines(fixed + 1)
    rollers = {}
    if lo.roller.size:
        axes = np.broadcast_to(lo.roller_axes, (lo.roller.size, 3))
        for a, name in enumerate("XYZ"):
            ids = lo.roller[axes[:, a]]
            if ids.size:
                rollers[a + 1] = f"ROLLER_{name}"
                t.append(f"*NSET, NSET=ROLLER_{name}")
                t += _set_lines(ids + 1)
    # the rigid indenter
    ind = lo.indenter
    ref = m.n + _REF_NODE_OFFSET
    tip = ind.axis_point_mm
    t += ["*NODE, NSET=INDENTER_REF", f"{ref}, {tip[0]:.9g}, {tip[1]:.9g}, {tip[2]:.9g}"]
    if hasattr(ind, "profile"):  # a body of revolution: ABAQUS's analytical surface of revolution
        o, a = np.asarray(ind.origin, float), np.asarray(ind.axis, float)
        b_pt = o + a
        prof = np.asarray(ind.profile, float)
        # the open outline from the axis round the body (ABAQUS: r, z along the axis, the
        # solid on the left of the direction of travel)
        t += ["*SURFACE, TYPE=REVOLUTION, NAME=INDENTER",
              f"{o[0]:.9g}, {o[1]:.9g}, {o[2]:.9g}, {b_pt[0]:.9g}, {b_pt[1]:.9g}, {b_pt[2]:.9g}",
              f"START, {prof[0, 0]:.9g}, {prof[0, 1]:.9g}"]
        t += [f"LINE, {r:.9g}, {h:.9g}" for r, h in prof[1:]]
        t += [f"*RIGID BODY, REF NODE={ref}, ANALYTICAL SURFACE=INDENTER"]
        facets = 0
    else:  # a mesh: R3D3 facets of its surface
        mesh = _indenter_mesh(ind)
        base = ref + 1
        t.append("*NODE, NSET=INDENTER_NODES")
        t += [f"{base + i}, {x:.9g}, {y:.9g}, {z:.9g}" for i, (x, y, z) in enumerate(mesh.vertices)]
        t.append("*ELEMENT, TYPE=R3D3, ELSET=INDENTER")
        e0 = m.n + _REF_NODE_OFFSET
        t += [f"{e0 + k}, {base + f[0]}, {base + f[1]}, {base + f[2]}" for k, f in enumerate(mesh.faces)]
        t += [f"*RIGID BODY, REF NODE={ref}, ELSET=INDENTER", "*SURFACE, NAME=INDENTER", "INDENTER, SPOS"]
        facets = int(len(mesh.faces))
    t += ["*SURFACE, TYPE=NODE, NAME=PARTICLES_SURF", "PARTICLES, 1.",
          "*SURFACE INTERACTION, NAME=IMPLANT_BONE", "*FRICTION", f"{lo.friction_coefficient:.9g}"]
    travel = float(exp.max_travel_mm if lo.stop_offset_mm is None else lo.stop_offset_mm)
    v = float(lo.indenter_speed_mm_s)
    ramp = float(lo.ramp_time_s)
    t_end = ramp + (travel - 0.5 * v * ramp) / v if v > 0 else 0.0
    t += ["*AMPLITUDE, NAME=PUSH, DEFINITION=SMOOTH STEP", f"0., 0., {ramp:.9g}, 1., {t_end:.9g}, 1."]
    t += ["*STEP, NLGEOM=YES", f"push: {travel:.4g} mm along +z at {v:.6g} mm/s", "*DYNAMIC, EXPLICIT",
          f", {t_end:.9g}"]
    if fixed.size:
        t += ["*BOUNDARY", "FIXED, 1, 3"]
    for dof, name in rollers.items():
        t += ["*BOUNDARY", f"{name}, {dof}, {dof}"]
    t += ["*BOUNDARY", f"{ref}, 1, 2", f"{ref}, 4, 6",
          "*BOUNDARY, TYPE=VELOCITY, AMPLITUDE=PUSH", f"{ref}, 3, 3, {v:.9g}",
          "*CONTACT PAIR, INTERACTION=IMPLANT_BONE, MECHANICAL CONSTRAINT=PENALTY", "PARTICLES_SURF, INDENTER",
          f"*OUTPUT, HISTORY, TIME INTERVAL={max(t_end / 400, 1e-12):.6g}", "*NODE OUTPUT, NSET=INDENTER_REF",
          "RF3, U3", "*OUTPUT, FIELD, NUMBER INTERVAL=10", "*NODE OUTPUT", "U, V", "*ELEMENT OUTPUT",
          "S, PEEQ", "*END STEP"]
    with atomic_path(out) as tmp:
        Path(tmp).write_text("\n".join(t) + "\n", encoding="utf-8")
    return {"particles": int(m.n), "total_volume_mm3": float(vol.sum()), "sections": sections,
            "fixed": int(fixed.size), "indenter_facets": facets, "step_time_s": t_end, "travel_mm": travel}


def _indenter_mesh(ind):
    """The indenter's surface as a trimesh in the world frame at offset 0 (a meshed implant's
    own; an analytic rod revolved at 96 sections)."""
    import trimesh

    if hasattr(ind, "profile"):
        prof = np.asarray(ind.profile, float)  # (r, h), h along the axis from the origin
        ring = trimesh.creation.revolve(prof, sections=96)
        if ring.volume < 0:
            ring.invert()
        o, a = np.asarray(ind.origin, float), np.asarray(ind.axis, float)
        if not np.allclose(a, (0.0, 0.0, 1.0)):
            raise InputError("the analytic rod's axis is not +z", "export a case with indenter.tilt_deg = 0")
        ring.apply_translation(o)
        return ring
    if ind.source and Path(ind.source).exists():
        from bonesph.sph.mesh_sdf import load_mesh
        from bonesph.sph.indenters import rotation_from_z

        mesh = load_mesh(ind.source)
        v = np.asarray(mesh.vertices, float)
        R = rotation_from_z(ind.axis)
        mesh = mesh.copy()
        mesh.vertices = (v - np.array([0.0, 0.0, v[:, 2].max()])) @ R.T + ind.tip
        return mesh
    raise InputError(f"the implant mesh {ind.source!r} is not on disk", "export from where the case's "
                     "mesh file is")


def read_abaqus_summary(path: Path) -> dict:
    """What a written deck holds, parsed back from its text (for tests and for a user's
    check): particle count, total particle volume (from the sections' characteristic
    lengths), the materials' elastic and plastic tables, the node sets, the friction."""
    text = Path(path).read_text(encoding="utf-8").splitlines()
    out: dict = {"elements": defaultdict(int), "sections": [], "materials": {}, "nsets": {}, "friction": None,
                 "velocity": None}
    kw, opts, current_mat, current_set, current_elset = None, {}, None, None, None
    for line in text:
        if line.startswith("**"):
            continue
        if line.startswith("*"):
            parts = [p.strip() for p in line[1:].split(",")]
            kw = parts[0].upper()
            opts = {p.split("=")[0].strip().upper(): (p.split("=")[1].strip() if "=" in p else True) for p in parts[1:]}
            if kw == "MATERIAL":
                current_mat = opts["NAME"]
                out["materials"][current_mat] = {"plastic": []}
            elif kw == "NSET":
                current_set = opts["NSET"]
                out["nsets"][current_set] = []
            elif kw == "ELEMENT":
                current_elset = (opts["TYPE"], opts["ELSET"])
            elif kw == "SOLID SECTION":
                out["sections"].append({"elset": opts["ELSET"], "material": opts["MATERIAL"]})
            continue
        vals = [v.strip() for v in line.split(",") if v.strip()]
        if kw == "ELEMENT":
            out["elements"][current_elset] += 1
        elif kw == "SOLID SECTION":
            out["sections"][-1]["L"] = float(vals[0])
        elif kw == "DENSITY":
            out["materials"][current_mat]["density"] = float(vals[0])
        elif kw == "ELASTIC":
            out["materials"][current_mat]["elastic"] = (float(vals[0]), float(vals[1]))
        elif kw == "PLASTIC":
            out["materials"][current_mat]["plastic"].append((float(vals[1]), float(vals[0])))
        elif kw == "NSET":
            out["nsets"][current_set] += [int(v) for v in vals]
        elif kw == "FRICTION":
            out["friction"] = float(vals[0])
        elif kw == "BOUNDARY" and opts.get("TYPE") == "VELOCITY":
            out["velocity"] = float(vals[3])
    pc3d = {es: n for (typ, es), n in out["elements"].items() if typ == "PC3D"}
    out["particles"] = int(sum(pc3d.values()))
    out["total_volume_mm3"] = float(sum((2.0 * s["L"]) ** 3 * pc3d[s["elset"]] for s in out["sections"]))
    out["elements"] = dict(out["elements"])
    return out


def write_lammps(case, exp, folder: Path) -> dict:
    """A LAMMPS SMD data file, input deck and the implant's STL of the assembled
    experiment (module docstring) into ``folder``; returns what was written."""
    _refuse_unexportable(case, exp, "export lammps")
    m = exp.model
    lo = m.loading
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    # TLSPH stops when particles of two types are neighbours: the bone only (the resin
    # jacket, a second material, is left out: module docstring)
    bone = next(b for b in m.materials if b.name == "bone") if any(b.name == "bone" for b in m.materials) \
        else m.materials[0]
    keep = np.sort(np.asarray(bone.idx, dtype=np.int64))
    materials = [bone]
    types = {bone.name: 1}
    left_out = int(m.n - keep.size)
    n = int(keep.size)
    atype = np.ones(n, np.int64)
    x0 = m.x0[keep]
    mass = m.mass[keep]
    vol = np.asarray(m.volume0, float)[keep]
    diam = 2.0 * m.smoothing_lengths(np.float64)[keep]  # SMD's "kernel diameter": twice bonesph's h
    rc = float(lo.contact_radius_mm) * np.ones(n)
    lo_box = np.asarray(m.domain_lo, float)
    hi_box = np.asarray(m.domain_hi, float)
    data = [f"bonesph {__version__} export of case {case.name}: SMD particles (units mm, N, s, t)", "",
            f"{n} atoms", f"{len(types) + 1} atom types", "",
            f"{lo_box[0]:.9g} {hi_box[0]:.9g} xlo xhi", f"{lo_box[1]:.9g} {hi_box[1]:.9g} ylo yhi",
            f"{lo_box[2] - 2 * exp.max_travel_mm:.9g} {hi_box[2]:.9g} zlo zhi", "", "Atoms # smd", ""]
    # read_data's smd columns: id type molecule volume mass kernel-diameter contact-radius x0 y0 z0 x y z
    # (the reference configuration, then the current one: the same here)
    data += [f"{i + 1} {atype[i]} 1 {vol[i]:.9g} {mass[i]:.9g} {diam[i]:.9g} {rc[i]:.9g} "
             f"{x:.9g} {y:.9g} {z:.9g} {x:.9g} {y:.9g} {z:.9g}" for i, (x, y, z) in enumerate(x0)]
    with atomic_path(folder / "particles.data") as tmp:
        Path(tmp).write_text("\n".join(data) + "\n", encoding="utf-8")
    mesh = _indenter_mesh(lo.indenter)
    with atomic_path(folder / "implant.stl") as tmp:
        mesh.export(tmp, file_type="stl_ascii")
    travel = float(exp.max_travel_mm if lo.stop_offset_mm is None else lo.stop_offset_mm)
    v = float(lo.indenter_speed_mm_s)
    lines = ["# bonesph export: LAMMPS SMD (TLSPH) deck of case " + case.name,
             "# what carries over and what does not: bonesph/io/decks.py; units mm, N, s, t (MPa, t/mm^3)",
             "units si", "dimension 3", "boundary f f f", "atom_style smd", "atom_modify map array", "newton off",
             f"comm_modify vel yes cutoff {3 * 2 * m.h:.6g}", f"neighbor {0.1 * 2 * m.h:.6g} bin",
             "neigh_modify every 1 delay 0 check yes", "read_data particles.data"]
    for b in materials:
        lines.append(f"group {b.name} type {types[b.name]}")
    fixed = np.intersect1d(np.asarray(lo.fixed, dtype=np.int64), keep)
    if fixed.size:  # the fixed bottom: the particles below the top of its layer
        z_cut = float(m.x0[fixed, 2].min()) - 0.25 * m.spacing_mm
        lines += [f"region rbase block EDGE EDGE EDGE EDGE {z_cut:.9g} EDGE units box", "group base region rbase"]
    n_t = len(types) + 1  # the implant's triangles: one more atom type (fix smd/wall_surface)
    lines += ["group tlsph union " + " ".join(b.name for b in materials),
              f"fix implant_stl all smd/wall_surface implant.stl {n_t} 65535",
              f"group implant type {n_t}",
              "pair_style hybrid/overlay smd/tlsph smd/tri_surface 1.0"]
    for b in materials:
        p = b.params
        k = types[b.name]
        if hasattr(p, "hardening_table"):
            kt, st = p.hardening_table
            slope = (st[1] - st[0]) / (kt[1] - kt[0]) if kt.size > 1 and kt[1] > kt[0] else 0.0
            strength = f"*STRENGTH_LINEAR_PLASTIC {st[0]:.9g} {slope:.9g}"
        elif getattr(p, "yield_stress_mpa", None):
            strength = f"*STRENGTH_LINEAR_PLASTIC {p.yield_stress_mpa:.9g} 0.0"
        else:
            strength = "*STRENGTH_LINEAR"
        lines.append(f"pair_coeff {k} {k} smd/tlsph *COMMON {p.density_t_per_mm3:.9g} {p.youngs_modulus_mpa:.9g} "
                     f"{p.poisson_ratio:.9g} 0.06 0.0 10.0 1.0 {strength} *EOS_LINEAR *END")
    for k in range(1, n_t - 1):  # TLSPH bonds particles of one type only: bone and resin are not glued
        for j in range(k + 1, n_t):
            lines.append(f"pair_coeff {k} {j} none")
    lines += [f"pair_coeff {k} {n_t} smd/tri_surface 1.0" for k in range(1, n_t)]
    lines += [f"pair_coeff {n_t} {n_t} none",
              f"fix move implant smd/move_tri_surf *LINEAR 0 0 {v:.9g}",
              "fix integ tlsph smd/integrate_tlsph", "fix dtfix tlsph smd/adjust_dt 0.2"]
    if fixed.size:
        lines.append("fix base_fix base smd/setvel 0 0 0")
    lines += ["compute fz implant reduce sum fz", "variable F equal -c_fz",
              "fix out all print 100 \"$(step) $(f_dtfix:%.6e) $(v_F:%.6e)\" file force.dat screen no "
              "title \"# step time[s] F[N]\"",
              "thermo 200", "thermo_style custom step f_dtfix dt v_F cpu",
              "run 0",
              "# -var steps N runs N steps; by default the run's travel",
              "variable steps index 0",
              f"if \"${{steps}} == 0\" then \"variable nrun equal ceil({travel:.9g}/({v:.9g}*dt))\" "
              "else \"variable nrun equal ${steps}\"",
              "run ${nrun}"]
    with atomic_path(folder / "in.bonesph") as tmp:
        Path(tmp).write_text("\n".join(lines) + "\n", encoding="utf-8")
    return {"particles": n, "total_volume_mm3": float(vol.sum()), "atom_types": len(types),
            "implant_triangles": int(len(mesh.faces)), "travel_mm": travel, "left_out_particles": left_out,
            "fixed": int(fixed.size)}

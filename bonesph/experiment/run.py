"""``bonesph run``: one indentation experiment, start to finish, into a run folder.

The run folder (everything written atomically or row by row, so a kill leaves what was
written readable; ``--resume`` continues from the last checkpoint):

    case.toml                the case as resolved (every default filled in)
    run.json                 status (running / complete / failed / interrupted),
                             versions, device, wall time, derived settings
    specimen.h5              the particle specimen the run used
    force_displacement.csv   one row every output.sample_mm (FORCE_COLUMNS)
    checkpoint.h5            state at the last checkpoint
    snapshots/*.vtp + snapshots.pvd   ParaView particle snapshots
    density/density_DDmm.tif microCT-like apparent density [g/cm^3], float32 [z, y, x]
    compaction/compaction_DDmm.png    coronal contour maps of the density change
    frames/                  the coronal slices of the video
    force_displacement.png, compaction.gif, summary.json (at the end)

A resumed run gives the force curve of an uninterrupted one: the neighbour lists are
rebuilt at every checkpoint in both, so both sum the same pairs in the same order.
"""

from __future__ import annotations

import math
import signal
import sys
import time
from contextlib import contextmanager
from pathlib import Path
from typing import Callable

import numpy as np

from bonesph import __version__
from bonesph.errors import InputError
from bonesph.experiment.case import Case, load_case, resolved_toml
from bonesph.experiment.records import ForceLog, load_checkpoint, read_force_log, save_checkpoint
from bonesph.io.jsonio import write_json

__all__ = ["run_case", "RunInterrupted", "summarise", "sigterm_as_interrupt"]


class RunInterrupted(RuntimeError):
    """The run was stopped (Ctrl-C, SIGTERM, or a step limit); its checkpoint stands."""


def _versions() -> dict:
    import numba
    import scipy

    return {"bonesph": __version__, "python": sys.version.split()[0], "numpy": np.__version__,
            "scipy": scipy.__version__, "numba": numba.__version__}


def model_fingerprint(model) -> str:
    """A digest of the model's particles (initial positions, masses, materials, in their
    order): a checkpoint's state only fits the model it was written for."""
    import hashlib

    d = hashlib.sha1(np.ascontiguousarray(model.x0, dtype=np.float64).tobytes())
    d.update(np.ascontiguousarray(model.mass, dtype=np.float64).tobytes())
    for b in model.materials:
        d.update(np.ascontiguousarray(b.idx, dtype=np.int64).tobytes())
    return d.hexdigest()


@contextmanager
def sigterm_as_interrupt():
    """SIGTERM raises KeyboardInterrupt inside the loop, so the run record is updated."""
    def handler(signum, frame):
        raise KeyboardInterrupt("SIGTERM")

    try:
        old = signal.signal(signal.SIGTERM, handler)
    except ValueError:  # not the main thread (Dask workers): leave signals alone
        yield
        return
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, old)


class _Stepper:
    """The same physics on CPU (bonesph.sph.solver.step) or GPU (GpuSolver, state
    downloaded only when outputs need the arrays)."""

    def __init__(self, model, state, device: str) -> None:
        self.model, self.state, self.device = model, state, device
        self.gpu = None
        if device == "cuda":
            from bonesph.sph.gpu import GpuSolver

            self.gpu = GpuSolver(model, state)

    def step(self) -> None:
        if self.gpu is not None:
            self.gpu.step()
        else:
            from bonesph.sph.solver import step

            step(self.model, self.state)

    def sync(self) -> None:
        """Make the host state's arrays current."""
        if self.gpu is not None:
            self.gpu.download(self.state)

    #: particles further than this many spacings beyond the specimen's initial box are
    #: stopped as ejecta (the solver's domain, which stops the run, is 20 spacings out)
    CATCH_SPACINGS = 10

    def catch_ejecta(self) -> int:
        """Stop particles thrown clear of the specimen (fragments squeezed out of the open
        face): their velocity is set to zero and the kinetic energy taken is booked as
        damping dissipation, so the ledger still closes. The same body (particle_loops.
        catch_body) on the CPU and on the GPU. Returns how many are held."""
        m, st = self.model, self.state
        margin = (20 - self.CATCH_SPACINGS) * m.spacing_mm
        lo = np.asarray(m.domain_lo + margin, dtype=np.float64)
        hi = np.asarray(m.domain_hi - margin, dtype=np.float64)
        if self.gpu is not None:
            held, ke = self.gpu.catch_ejecta(lo, hi)
        else:
            from bonesph.sph import _cpu

            n = st.x.shape[0]
            ke_i, held_i = np.empty(n), np.empty(n)
            _cpu.catch_ejecta(st.x, st.v, st.acc, m.mass, lo, hi, ke_i, held_i)
            held, ke = int(held_i.sum()), float(ke_i.sum())
        st.energy["damping_dissipation"] += ke
        return held

    def check(self) -> int:
        """Catch ejecta, then stop on NaN or on particles leaving the domain (on the GPU the
        host copy is refreshed first when particles were held)."""
        from bonesph.sph.solver import check_state

        held = self.catch_ejecta()
        if self.gpu is not None and held:
            self.sync()
        check_state(self.model, self.state)
        return held

    def reset_neighbours(self) -> None:
        """Drop the neighbour lists (rebuilt on the next step): a resumed run rebuilds
        them at the same step, so both runs sum the same pairs in the same order."""
        self.state.cache.clear()


class _Reporter:
    """A rich bar (depth, force, steps/s, time left) on a terminal, log lines elsewhere."""

    def __init__(self, name: str, travel_mm: float, echo: Callable[[str], None], stream=None,
                 enabled: bool = True) -> None:
        self.stream = stream or sys.stderr
        self.enabled = enabled
        self.name, self.total, self.echo = name, travel_mm, echo
        self.bar = None
        self.last_log = -1.0
        self.t_last = time.perf_counter()

    def __enter__(self):
        if self.enabled and self.stream.isatty():
            from rich.console import Console
            from rich.progress import BarColumn, Progress, TextColumn, TimeRemainingColumn

            self.bar = Progress(TextColumn("{task.description}"), BarColumn(),
                                TextColumn("{task.fields[depth]:6.3f} / {task.total:.2f} mm"),
                                TextColumn("F {task.fields[force]:8.2f} N"),
                                TextColumn("{task.fields[rate]:6.0f} steps/s"), TimeRemainingColumn(),
                                console=Console(file=self.stream), transient=True)
            self.bar.__enter__()
            self.task = self.bar.add_task(self.name, total=self.total, depth=0.0, force=0.0, rate=0.0)
        return self

    def update(self, travel: float, depth: float, force: float, rate: float, eta_s: float,
               total: float | None = None) -> None:
        """``travel`` of ``total`` [mm] done (total: the travel at which the run ends, once
        known; the re-zeroing point moves it), ``depth`` as the run counts it."""
        if total is not None:
            self.total = total
        if self.bar is not None:
            self.bar.update(self.task, total=self.total, completed=travel, depth=depth, force=force, rate=rate)
            return
        if not self.enabled:
            return
        frac = travel / self.total if self.total else 1.0
        now = time.perf_counter()
        if frac - self.last_log >= 0.05 or now - self.t_last > 60:
            self.last_log, self.t_last = frac, now
            print(f"[bonesph] {self.name}: depth {depth:6.3f} mm ({100 * frac:5.1f} %), force {force:8.2f} N, "
                  f"{rate:6.0f} steps/s, {eta_s / 60:5.1f} min left", file=self.stream, flush=True)

    def __exit__(self, *exc):
        if self.bar is not None:
            self.bar.__exit__(*exc)
        return False


def _fresh_progress(case: Case, gap: float) -> dict:
    o = case.output
    return {"rows": 0, "next_sample": -gap, "next_checkpoint": o.checkpoint_mm, "next_snapshot": 0.0,
            "next_frame": 0.0, "next_density": 0.0, "snapshots": [], "frames": [], "density": [],
            "zeroed": False, "ke_ratio_max": 0.0, "ke_samples_over": 0, "ke_samples": 0, "ke_warned": False,
            "wall_s": 0.0, "steps_run": 0}


def run_case(case: Case, out: str | Path, *, device: str = "cpu", resume: bool = False,
             echo: Callable[[str], None] = print, command: str = "", max_steps: int | None = None,
             specimen=None, progress: bool = True) -> dict:
    """Run the case into ``out`` (see the module docstring) and return the summary.

    Args:
        case: the validated case.
        out: run folder.
        device: 'cpu' or 'cuda'.
        resume: continue the unfinished run in ``out`` from its checkpoint.
        echo: where messages go.
        command: the command line, for the record.
        max_steps: stop (as if killed) after this many steps of this call (tests).
        specimen: use this particle specimen instead of building the case's (the demo
            runs two tips on one specimen); it is saved in the run folder.
        progress: show the progress bar / log lines (off in Dask workers).

    Raises:
        InputError: bad case or run folder (before any computing).
        RunInterrupted: stopped by a signal or max_steps; resume with ``resume=True``.
        bonesph.sph.solver.SolverError: the run went unstable (recorded in run.json).
    """
    from bonesph.experiment.assemble import build_experiment, build_specimen, precheck
    from bonesph.io.specimen_file import load_specimen, save_specimen
    from bonesph.sph.solver import initial_state, set_device

    out = Path(out)
    record_path = out / "run.json"
    ckpt_path = out / "checkpoint.h5"
    if resume:
        if not ckpt_path.exists():
            raise InputError(f"{out} holds no checkpoint to resume", "run without --resume to start the run")
        saved = load_case(out / "case.toml")
        if saved.model_dump() != case.model_dump():
            raise InputError(f"the case differs from the one the run in {out} started with",
                             f"resume with the run's own case: bonesph run {out / 'case.toml'} --out {out} --resume")
        import json

        rec = json.loads(record_path.read_text()) if record_path.exists() else {}
        if rec.get("status") == "complete":
            echo(f"{out}: the run is already complete")
            return json.loads((out / "summary.json").read_text())
    elif record_path.exists() or ckpt_path.exists():
        raise InputError(f"{out} already holds a run", "choose another --out, delete that folder, or continue an "
                         "unfinished run with --resume")
    precheck(case)
    set_device(device)
    out.mkdir(parents=True, exist_ok=True)
    t_start = time.perf_counter()
    record = {"status": "running", "name": case.name, "command": command, "device": device,
              "versions": _versions(), "started": time.strftime("%Y-%m-%dT%H:%M:%S%z")}
    if not resume:
        from bonesph.io.atomic import atomic_path

        with atomic_path(out / "case.toml") as tmp:
            tmp.write_text(resolved_toml(case, header=f"bonesph {__version__} case, as resolved\n{command}"),
                           encoding="utf-8")
    write_json(record_path, record)
    try:
        if (out / "specimen.h5").exists():
            spec = load_specimen(out / "specimen.h5")
        else:
            if specimen is None:
                from bonesph.io.progress import progress_reporter

                with progress_reporter("building the specimen") as update:
                    specimen = build_specimen(case, progress=update, command=command)
            spec = specimen
            save_specimen(out / "specimen.h5", spec)
        exp = build_experiment(case, spec)
    except BaseException as exc:
        record.update(status="failed", error=str(exc))
        write_json(record_path, record)
        raise
    record["derived"] = exp.derived
    write_json(record_path, record)
    m = exp.model
    per = exp.derived
    echo(f"{case.name}: {per['particles']} particles ({per['bone_particles']} bone, {per['resin_particles']} "
         f"resin), spacing {per['spacing_mm']:.4f} mm; {case.indenter.tip} tip {case.indenter.diameter_mm:g} mm, "
         f"{case.loading.depth_mm:g} mm deep at {exp.speed_mm_s:.4g} mm/s ({100 * per['speed_over_bone_wave_speed']:.2g} "
         f"% of the bone's wave speed), resin mass scaling {exp.resin_mass_scaling:.3g}")
    post = _Post(case, exp, out)
    fingerprint = model_fingerprint(m)
    if resume:
        state, prog = load_checkpoint(ckpt_path)
        if prog.get("model_fingerprint", fingerprint) != fingerprint:
            raise InputError(f"the checkpoint in {out} belongs to a model with other particles than this case "
                             "gives (another specimen, case or bonesph version)",
                             "start the run again in a new folder (or delete this one)")
        echo(f"resuming at depth {state.indenter_offset_mm - exp.start_gap_mm:.3f} mm (step {state.step})")
        post.trim(prog)
    else:
        state = initial_state(m)
        prog = _fresh_progress(case, exp.start_gap_mm)
        prog["model_fingerprint"] = fingerprint
    log = ForceLog(out / "force_displacement.csv", keep_rows=prog["rows"] if resume else None)
    stepper = _Stepper(m, state, device)
    status = "complete"
    try:
        with sigterm_as_interrupt(), _Reporter(case.name, exp.travel_mm, echo, enabled=progress) as rep:
            _loop(case, exp, stepper, log, post, prog, rep, echo, max_steps, t_start)
    except KeyboardInterrupt:
        status = "interrupted"
    except RunInterrupted:
        status = "interrupted"
    except Exception as exc:
        record.update(status="failed", error=str(exc), wall_s=prog["wall_s"] + time.perf_counter() - t_start)
        write_json(record_path, record)
        raise
    finally:
        log.close()
    prog_wall = prog["wall_s"]
    if status == "interrupted":
        record.update(status="interrupted", wall_s=prog_wall,
                      note="stopped; continue with --resume (from the last checkpoint)")
        write_json(record_path, record)
        raise RunInterrupted(f"run stopped at step {state.step}; continue it with --resume")
    summary = summarise(case, exp, out, prog, state)
    record.update(status="complete", wall_s=prog_wall, finished=time.strftime("%Y-%m-%dT%H:%M:%S%z"))
    write_json(record_path, record)
    return summary


def _loop(case, exp, stepper, log, post, prog, rep, echo, max_steps, t_start) -> None:
    from bonesph.sph.solver import energy_balance

    st = stepper.state
    o, lo = case.output, case.loading
    gap = exp.start_gap_mm
    t_seg = time.perf_counter()
    steps_seg = 0
    t_wall0 = prog["wall_s"]
    calls = 0
    while True:
        d = st.indenter_offset_mm - gap
        done = st.indenter_offset_mm >= _run_end(exp, lo, prog)[0] - 1e-12
        need_arrays = d >= prog["next_frame"] or d >= prog["next_snapshot"] or d >= prog["next_density"] \
            or d >= prog["next_checkpoint"] or done
        if d >= prog["next_sample"] or done:
            e = energy_balance(st)
            log.append({"step": st.step, "time_s": st.t, "displacement_mm": d, "force_N": st.indenter_force_n,
                        "n_contact": st.n_contact, "kinetic_mJ": e["kinetic"], "internal_mJ": e["internal"],
                        "plastic_mJ": e["plastic_dissipation"], "viscous_mJ": e["viscous_dissipation"],
                        "friction_mJ": e["friction_dissipation"], "external_mJ": e["external_work"],
                        "balance_error_rel": e["balance_error_rel"]})
            prog["rows"] = log.rows
            while prog["next_sample"] <= d:
                prog["next_sample"] += o.sample_mm
            _kinetic_check(prog, st, e, lo, echo, d)
        if need_arrays:
            stepper.sync()
            prog["ejecta"] = max(prog.get("ejecta", 0), stepper.check())
            post.outputs(st, d, prog, done)
            if d >= prog["next_checkpoint"] or done:
                while prog["next_checkpoint"] <= d:
                    prog["next_checkpoint"] += o.checkpoint_mm
                prog["wall_s"] = t_wall0 + time.perf_counter() - t_start
                stepper.reset_neighbours()
                save_checkpoint(Path(post.out) / "checkpoint.h5", st, prog)
        if done:
            prog["wall_s"] = t_wall0 + time.perf_counter() - t_start
            return
        if max_steps is not None and calls >= max_steps:
            prog["wall_s"] = t_wall0 + time.perf_counter() - t_start
            raise RunInterrupted("max_steps reached")
        stepper.step()
        calls += 1
        steps_seg += 1
        prog["steps_run"] += 1
        if st.step % 20 == 0:
            # the CPU also checks for NaN and escapes here; the GPU only at output steps,
            # where its arrays come back to the host
            held = stepper.check() if stepper.gpu is None else stepper.catch_ejecta()
            prog["ejecta"] = max(prog.get("ejecta", 0), held)
        if steps_seg % 20 == 0:
            now = time.perf_counter()
            rate = steps_seg / max(now - t_seg, 1e-9)
            # the travel per step at the steady speed: during the start-up ramp the current
            # speed would put the first estimates at hours (132 min on the demo's cone)
            speed = max(st.indenter_speed, stepper.model.loading.indenter_speed_mm_s)
            per_step = max(st.dt * max(speed, 1e-300), 1e-300)
            end, d_from = _run_end(exp, lo, prog)
            eta = max(end - st.indenter_offset_mm, 0.0) / per_step / max(rate, 1e-9)
            rep.update(st.indenter_offset_mm, d - d_from, st.indenter_force_n, rate, eta, total=end)
            if now - t_seg > 30:
                t_seg, steps_seg = now, 0


def _run_end(exp, lo, prog: dict) -> tuple[float, float]:
    """(the indenter offset at which the run ends, the displacement its depth is counted
    from) [mm]: the travel from contact, and contact; or, with depth_from = "zero_force"
    once the force has reached the re-zeroing threshold, that point plus the depth, and
    that point (the study's curve). Never past max_travel."""
    if lo.depth_from == "zero_force" and prog["zeroed"]:
        return min(exp.start_gap_mm + prog["zero_d"] + lo.depth_mm, exp.max_travel_mm), prog["zero_d"]
    # counted from contact, or the force has not reached the re-zeroing threshold (yet)
    return min(exp.travel_mm, exp.max_travel_mm), 0.0


def _kinetic_check(prog: dict, st, e: dict, lo, echo, d: float) -> None:
    """Kinetic / internal energy once the indenter bears on the bone (from the force
    first reaching the re-zeroing threshold, where the study's curve starts): the
    quasi-static check. The maximum is kept over all of it and, separately, from 1 mm
    past the re-zeroing point on (the first touch is a small impact whose kinetic energy
    dominates while little is stored)."""
    if not prog["zeroed"]:
        if st.indenter_force_n >= lo.zero_force_n and e["internal"] > 0:
            prog["zeroed"] = True
            prog["zero_d"] = d
            if lo.depth_from == "zero_force":
                echo(f"re-zeroed: the force reached {lo.zero_force_n:g} N at {d:.3f} mm past contact; the depth "
                     f"is counted from here ({lo.depth_mm:g} mm to go)")
        else:
            return
    ratio = e["kinetic"] / e["internal"] if e["internal"] > 0 else math.inf
    prog["ke_samples"] += 1
    prog["ke_ratio_max"] = max(prog["ke_ratio_max"], ratio)
    if d >= prog["zero_d"] + 1.0:
        prog["ke_ratio_max_from_1mm"] = max(prog.get("ke_ratio_max_from_1mm", 0.0), ratio)
    if ratio > lo.kinetic_limit:
        prog["ke_samples_over"] += 1
        if not prog["ke_warned"]:
            prog["ke_warned"] = True
            echo(f"note: kinetic energy is {100 * ratio:.1f} % of the internal energy at depth {d:.3f} mm "
                 f"(limit {100 * lo.kinetic_limit:g} %): not quasi-static there; summary.json reports how long "
                 "(lower loading.speed_fraction if it lasts)")


class _Post:
    """Outputs that need the particle arrays: snapshots, video frames, density volumes."""

    def __init__(self, case: Case, exp, out: Path) -> None:
        from bonesph.analysis.compaction import deposit

        self.case, self.exp, self.out = case, exp, Path(out)
        m = exp.model
        self.bone = m.materials[0].idx
        self.tissue = float(m.rho0[self.bone[0]]) if self.bone.size else 1.0
        self.grid = _density_grid(case, exp)
        self.rho0 = deposit(m.x0[self.bone], m.mass[self.bone], self.grid)
        self.axis_xy = tuple(exp.derived["indenter_centre_xy_mm"])
        from bonesph.analysis.compaction import coronal_index

        self.j = coronal_index(self.grid, self.axis_xy[1])
        self.extent = _extent(self.grid)

    # ------------------------------------------------------------------ the fields
    def delta(self, st) -> tuple[np.ndarray, np.ndarray]:
        """(smoothed relative-density change [z, y, x], NaN inside the indenter; the
        unsmoothed apparent density it came from [t/mm^3])."""
        from bonesph.analysis.compaction import compaction_delta, deposit, outside_indenter

        m = self.exp.model
        rho = deposit(st.x[self.bone], m.mass[self.bone], self.grid)
        keep = outside_indenter(self.grid, m.loading.indenter, st.indenter_offset_mm)
        return compaction_delta(rho, self.rho0, keep, tissue_density=self.tissue,
                                sigma_mm=self.case.output.smoothing_mm, voxel_mm=self.grid.voxel_mm), rho

    def trim(self, prog: dict) -> None:
        """After a resume: remove the video frames written after the checkpoint (the
        snapshots and density volumes written after it are overwritten as the run
        passes their depths again)."""
        keep = {f["file"] for f in prog["frames"]}
        for f in (self.out / "frames").glob("frame_*.npy"):
            if f.name not in keep:
                f.unlink()

    def outputs(self, st, d: float, prog: dict, done: bool) -> None:
        o = self.case.output
        delta = rho = None
        if o.video and ((d >= prog["next_frame"] and d >= 0) or done):
            delta, rho = self.delta(st)
            name = f"frame_{len(prog['frames']):04d}.npy"
            (self.out / "frames").mkdir(exist_ok=True)
            from bonesph.io.atomic import atomic_path

            with atomic_path(self.out / "frames" / name) as tmp:
                np.save(tmp, np.stack([delta[:, self.j, :].astype(np.float32)]))
            prog["frames"].append({"file": name, "depth_mm": d})
            while prog["next_frame"] <= d:
                prog["next_frame"] += o.frame_mm
        if (d >= prog["next_snapshot"] and d >= 0) or done:
            self.snapshot(st, d, prog)
            while prog["next_snapshot"] <= d:
                prog["next_snapshot"] += o.snapshot_mm
        if (d >= prog["next_density"] and d >= 0) or done:
            if delta is None:
                delta, rho = self.delta(st)
            self.density_outputs(rho, d, delta, prog)
            while prog["next_density"] <= d:
                prog["next_density"] += o.density_mm

    def snapshot(self, st, d: float, prog: dict) -> None:
        from bonesph.io.vtk import write_pvd, write_vtp

        m = self.exp.model
        sig = st.sig.astype(np.float64)
        dev = sig - np.trace(sig, axis1=1, axis2=2)[:, None, None] / 3 * np.eye(3)
        vm = np.sqrt(1.5 * (dev * dev).sum(axis=(1, 2)))
        mat_id = np.zeros(m.n, np.uint8)
        for b in m.materials:
            mat_id[b.idx] = 0 if b.name == "bone" else 1
        eps_p = st.mat[:, 0].astype(np.float64) if st.mat.shape[1] else np.zeros(m.n)
        name = f"snapshot_{len(prog['snapshots']):04d}.vtp"
        write_vtp(self.out / "snapshots" / name, st.x, {
            "particle_id": m.original_index.astype(np.int64), "material_id": mat_id,
            "velocity_mm_s": st.v.astype(np.float64), "displacement_mm": (st.x - m.x0).astype(np.float64),
            "stress_MPa": sig, "von_mises_MPa": vm, "pressure_MPa": -np.trace(sig, axis1=1, axis2=2) / 3,
            "eq_plastic_strain": eps_p, "density_change": (st.rho / m.rho0 - 1).astype(np.float64)})
        prog["snapshots"].append({"file": f"snapshots/{name}", "depth_mm": d, "time_s": st.t})
        write_pvd(self.out / "snapshots.pvd", [(s["depth_mm"], s["file"]) for s in prog["snapshots"]])

    def density_outputs(self, rho: np.ndarray, d: float, delta: np.ndarray, prog: dict) -> None:
        import tifffile

        from bonesph.analysis.compaction import G_PER_CM3, figure_of_merit
        from bonesph.experiment.figures import plot_compaction_map
        from bonesph.io.atomic import atomic_path

        tag = f"{d:05.2f}mm"
        (self.out / "density").mkdir(exist_ok=True)
        v = self.grid.voxel_mm
        with atomic_path(self.out / "density" / f"density_{tag}.tif") as tmp:
            tifffile.imwrite(tmp, (rho * G_PER_CM3).astype(np.float32), imagej=True,
                             resolution=(1.0 / v, 1.0 / v),
                             metadata={"spacing": v, "unit": "mm", "axes": "ZYX",
                                       "Info": f"bonesph apparent density [g/cm^3] at depth {d:.3f} mm; "
                                               f"origin {list(self.grid.origin_mm)} mm"})
        tip_z = d  # the tip's depth below the open face
        ind = self.case.indenter
        fom = figure_of_merit(delta, self.grid, centre_xy=self.axis_xy, radius_mm=0.5 * ind.diameter_mm,
                              tip_z_mm=tip_z, half_angle_deg=0.5 * ind.vertex_angle_deg if ind.tip == "cone" else None)
        fom["depth_mm"] = d
        prog["density"].append(fom)
        plot_compaction_map(self.out / "compaction" / f"compaction_{tag}.png", delta[:, self.j, :], self.extent,
                            title=f"{self.case.name}: density change\ndepth {d:.2f} mm (coronal, y = "
                                  f"{self.axis_xy[1]:.2f} mm)")


def _density_grid(case: Case, exp):
    """The density-volume grid over the bone block (voxel: output.density_voxel_mm or
    half a particle spacing)."""
    from bonesph.analysis.compaction import DensityGrid

    box = exp.specimen.bone_box_mm
    return DensityGrid.over_box(box[0], box[1], case.output.density_voxel_mm or 0.5 * exp.derived["spacing_mm"])


def _extent(grid) -> tuple[float, float, float, float]:
    """(x0, x1, z0, z1) of a grid's coronal plane [mm]."""
    return (grid.origin_mm[0], grid.origin_mm[0] + grid.shape_zyx[2] * grid.voxel_mm,
            grid.origin_mm[2], grid.origin_mm[2] + grid.shape_zyx[0] * grid.voxel_mm)


def _depth_reached(case: Case, proc: dict, log) -> bool:
    """Whether the run reached its depth (counted as the case says) before the room above
    the fixed bottom ran out."""
    d = log["displacement_mm"]
    if not d.size:
        return False
    if case.loading.depth_from == "contact":
        return bool(d[-1] >= case.loading.depth_mm - 1e-9)
    z = proc.get("zero_at_displacement_mm")
    return z is not None and bool(d[-1] - z >= case.loading.depth_mm - 1e-6)


def summarise(case: Case, exp, out: Path, prog: dict, state) -> dict:
    """summary.json, force_displacement.png and the video, from the run folder."""
    from bonesph.analysis.curve import processed_curve
    from bonesph.experiment.figures import plot_force_curve, write_video

    out = Path(out)
    log = read_force_log(out / "force_displacement.csv")
    proc = processed_curve(log["displacement_mm"], log["force_N"], zero_force_n=case.loading.zero_force_n)
    plot_force_curve(out / "force_displacement.png", log["displacement_mm"], log["force_N"], proc,
                     title=f"{case.name}: {case.indenter.tip} tip, {case.indenter.diameter_mm:g} mm")
    if case.output.video and prog["frames"]:
        frames = [np.load(out / "frames" / f["file"])[0] for f in prog["frames"]]
        write_video(out / "compaction.gif", frames, [f["depth_mm"] for f in prog["frames"]],
                    _extent(_density_grid(case, exp)), title=f"{case.name}")
    steps = int(state.step)
    wall = prog["wall_s"]
    final = prog["density"][-1] if prog["density"] else None
    summary = {
        "name": case.name, "tip": case.indenter.tip, "diameter_mm": case.indenter.diameter_mm,
        "depth_mm": case.loading.depth_mm, "depth_from": case.loading.depth_from,
        "travel_mm": float(log["displacement_mm"][-1]) if log["displacement_mm"].size else 0.0,
        "depth_reached": _depth_reached(case, proc, log),
        "particles": exp.derived["particles"],
        "bone_particles": exp.derived["bone_particles"], "resin_particles": exp.derived["resin_particles"],
        "steps": steps, "wall_s": wall, "steps_per_s": prog["steps_run"] / wall if wall > 0 else None,
        "processed_curve": proc,
        "peak_force_n": proc["peak_force_n"],
        "forces_at_mm": proc["forces_at_mm"],
        "compaction": {"definition": "relative-density gain ahead of the tip (r < a, one radius deep) vs "
                                     "the sleeve around the indenter's side (R(z) < r < R(z) + a, open face "
                                     "to tip; R(z) the indenter radius at depth z); bolus_index = "
                                     "(ahead - side) / (|ahead| + |side|)",
                       "final": final, "by_depth": prog["density"]},
        "quasi_static": {"kinetic_limit": case.loading.kinetic_limit, "ke_over_ie_max": prog["ke_ratio_max"],
                         "ke_over_ie_max_from_1mm": prog.get("ke_ratio_max_from_1mm"),
                         "samples_checked": prog["ke_samples"], "samples_over_limit": prog["ke_samples_over"],
                         "checked_from": f"the force first reaching {case.loading.zero_force_n:g} N"},
        "ejected_particles_held": prog.get("ejecta", 0),
        "energy_balance_error_rel": float(log["balance_error_rel"][-1]) if log["balance_error_rel"].size else None,
        "derived": exp.derived,
    }
    write_json(out / "summary.json", summary)
    return summary

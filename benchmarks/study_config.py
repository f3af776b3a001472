"""The study's own configuration, timed: specimens 1 (flat) and 4 (cone) at the study's
0.139 mm particles (pool 4, the binary > 50 % rule), the 1 mm resin jacket as particles,
the fitted material, 10 mm past the 5 N re-zeroing.

    python benchmarks/study_config.py [--specimens 1 4] [--steps 300] [--jacket particles|wall]
                                      [--full OUT] [--speed-fraction 0.01] [--cfl 0.4]

By default it builds each model, times ``--steps`` steps in contact (after the indenter
has been brought to the surface) and projects the whole run: steps = travel / (speed
x dt) with the run's own dt, wall = steps x the measured median step (the neighbour
rebuilds included at the rate they happened). ``--full OUT`` runs the whole case with
``bonesph run`` machinery into OUT/<name> instead (hours at today's speed) and reports
its measured wall time.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent


def study_case(row: int, *, jacket: str, speed_fraction: float, cfl: float | None, resin_coarsening: int = 1,
               pool: int = 4, resin_fine_layers: int = 0) -> dict:
    """The case dict of specimen ``row`` in the study's configuration (cfl None: the
    solver's default; resin_coarsening k > 1: the resin as particles of k times the
    spacing; pool: voxels per particle, 4 the study's 0.139 mm)."""
    from bonesph.experiment.study import expand_study
    from bonesph.sph.settings import SolverSettings

    cfl = SolverSettings().cfl if cfl is None else cfl
    data = {"name": "study-config", "_base_dir": str(ROOT / "validation"),
            "base": {"specimen": {"size_mm": [10.0, 10.0, 20.0], "pool": pool, "fill_fraction": 0.5,
                                  "jacket": jacket, "resin_mm": 1.0, "seed": 0,
                                  **({"resin_coarsening": resin_coarsening, "resin_fine_layers": resin_fine_layers}
                                     if resin_coarsening > 1 else {})},
                     "indenter": {"diameter_mm": 5.0, "vertex_angle_deg": 55.0, "friction": 0.15},
                     "loading": {"depth_mm": 10.0, "speed_fraction": speed_fraction},
                     "solver": {"cfl": cfl},
                     "materials": {"file": "fitted_material.toml"}},
            "cases": [{"specimen_row": row}]}
    if jacket != "particles":
        del data["base"]["specimen"]["resin_mm"]
    return expand_study(data)[1][0][2]


def project(case_d: dict, steps: int) -> dict:
    from bonesph.experiment.assemble import build_experiment, build_specimen
    from bonesph.experiment.case import parse_case
    from bonesph.sph.step import make_stepper

    case = parse_case(case_d)
    t0 = time.perf_counter()
    exp = build_experiment(case, build_specimen(case))
    t_build = time.perf_counter() - t0
    m = exp.model
    stp = make_stepper(m)
    st = stp.edit()
    # bring the indenter to the surface (the approach is travel like any other)
    st.indenter_offset_mm = exp.start_gap_mm
    for _ in range(5):
        stp.step()
    ts = []
    rebuilds0 = stp.workspace.verlet.rebuilds
    for _ in range(steps):
        t1 = time.perf_counter()
        stp.step()
        ts.append(time.perf_counter() - t1)
    dt = float(stp.state.dt)
    travel = float(exp.max_travel_mm if case.loading.depth_from != "contact" else exp.travel_mm)
    # the run stops 10 mm past the re-zeroing: about the gap + 10 mm + the travel to 5 N
    n_steps = int(np.ceil((exp.start_gap_mm + case.loading.depth_mm + 0.5) / (exp.speed_mm_s * dt)))
    t_med = float(np.median(ts))
    t_mean = float(np.mean(ts))
    return {"name": case.name, "particles": m.n, "bone_particles": exp.derived["bone_particles"],
            "resin_particles": exp.derived["resin_particles"], "dt_s": dt, "speed_mm_s": exp.speed_mm_s,
            "steps_projected": n_steps, "step_ms_median": 1e3 * t_med, "step_ms_mean": 1e3 * t_mean,
            "rebuilds_in_timed_steps": stp.workspace.verlet.rebuilds - rebuilds0,
            "particle_steps_per_s": m.n / t_mean, "wall_projected_min": n_steps * t_mean / 60,
            "build_s": t_build, "max_travel_mm": travel}


def full(case_d: dict, out: Path) -> dict:
    from bonesph.experiment.case import parse_case
    from bonesph.experiment.run import run_case

    case = parse_case(case_d)
    folder = out / case.name
    resume = (folder / "checkpoint.h5").exists()
    s = run_case(case, folder, resume=resume, command="benchmarks/study_config.py --full")
    return {"name": case.name, "particles": s["particles"], "steps": s["steps"], "wall_min": s["wall_s"] / 60,
            "forces_at_mm": s["forces_at_mm"], "ke_over_ie_max": s["quasi_static"]["ke_over_ie_max"]}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--specimens", nargs="+", type=int, default=[1, 4])
    ap.add_argument("--steps", type=int, default=300)
    ap.add_argument("--jacket", default="particles", choices=["particles", "wall"])
    ap.add_argument("--speed-fraction", type=float, default=0.01)
    ap.add_argument("--cfl", type=float, default=None, help="default: the solver's")
    ap.add_argument("--full", type=Path, default=None)
    ap.add_argument("--resin-coarsening", type=int, default=1,
                    help="resin particles of k x the spacing (1: the study's)")
    ap.add_argument("--pool", type=int, default=4, help="voxels per particle (4: the study's 0.139 mm)")
    ap.add_argument("--resin-fine-layers", type=int, default=0, help="resin layers next to the bone kept fine")
    a = ap.parse_args()
    rows = []
    for row in a.specimens:
        d = study_case(row, jacket=a.jacket, speed_fraction=a.speed_fraction, cfl=a.cfl,
                       resin_coarsening=a.resin_coarsening, pool=a.pool, resin_fine_layers=a.resin_fine_layers)
        r = full(d, a.full) if a.full else project(d, a.steps)
        rows.append(r)
        print(json.dumps(r, indent=1), flush=True)
    if not a.full:
        print("\n| case | particles (bone + resin) | dt [s] | steps | ms / step | particle-steps/s | projected wall |")
        print("|---|---|---|---|---|---|---|")
        for r in rows:
            print(f"| {r['name']} | {r['particles']:,} ({r['bone_particles']:,} + {r['resin_particles']:,}) | "
                  f"{r['dt_s']:.3e} | {r['steps_projected']:,} | {r['step_ms_mean']:.0f} | "
                  f"{r['particle_steps_per_s']:.2e} | {r['wall_projected_min']:.0f} min |")


if __name__ == "__main__":
    main()

"""bonesph's side of the c1 speed peer (../shared/peers/lammps/): an elastic 40 x 40 x 20
block, dx 0.1 mm, bottom layer fixed, a frictionless rigid flat punch a = 0.8 mm pushed to
d = 0.03 a = 0.024 mm over 20 P-wave transits of the height, then held; prints the peer
table's row (steps, wall, particle-steps/s, K / (2 a_eff E*) against the FE's 1.419).

    python benchmarks/peer_c1.py [--hold-transits 3] [--lammps-log log.lammps]
                                 [--cfl 0.4] [--dtype float64] [--device cpu|cuda] [--json]

The punch is bonesph's own: an SDF flat cylinder with penalty contact, so the particles
under it are pushed, not driven; the stiffness is read, as the FE prescribes the surface's
displacement, from the mean z travel of the particles in contact (K = F / d_surf), and
a_eff = sqrt(n_top dx^2 / pi) with n_top the 208 top particles with r <= a, as the deck.
The hold is damped at the block's fundamental frequency (dynamic relaxation), which the
loading itself is not. JIT compilation is kept out of the wall time (a small warm-up
block first, from the cache after the first run).

``--lammps-log`` reads the peer's log.lammps (its PARAMS, FINAL and Loop time lines) and
prints both rows with the ratios; run the two back to back, nothing else on the machine.
"""

from __future__ import annotations

import argparse
import json
import math
import re
import time
from pathlib import Path

import numpy as np

#: the c1 case of ../shared/peers/lammps/in.flat_punch
DX, NX, NZ, AR, DA, NT = 0.1, 40, 20, 8, 0.03, 20
E, NU, RHO = 300.0, 0.3, 1.8e-9
#: K / (2 a E*) of the hex8 FE of the same block, extrapolated in the element size (README there)
FE_RATIO = 1.419


def _model(nx: int, nz: int, *, cfl: float, dtype: str, loading=None, h_factor: float | None = None):
    from bonesph.sph.materials import elastic
    from bonesph.sph.model import build_model
    from bonesph.sph.settings import SolverSettings
    from bonesph.verification.setups import lattice

    par = elastic.ElasticParams(youngs_modulus_mpa=E, poisson_ratio=NU, density_t_per_mm3=RHO)
    x = lattice(nx, nx, nz, DX)
    s = SolverSettings(cfl=cfl, dtype=dtype, **({} if h_factor is None else {"h_factor": h_factor}))
    return build_model(x, spacing_mm=DX, materials=[("block", elastic, par, np.arange(len(x)))], settings=s,
                       loading=loading), par


def run_c1(*, hold_transits: float = 3.0, cfl: float | None = None, dtype: str = "float64",
           stiffness_factor: float = 2.0, nx: int = NX, nz: int = NZ, device: str = "cpu",
           h_factor: float | None = None) -> dict:
    """The c1 indentation; returns its row (steps, wall_s, particle_steps_per_s, ratio, ...).
    cfl None: the solver's default."""
    from dataclasses import replace

    from bonesph.sph.indenters import Indenter
    from bonesph.sph.materials import elastic
    from bonesph.sph.model import Loading
    from bonesph.sph.settings import SolverSettings
    from bonesph.sph.step import Stepper, make_stepper
    from bonesph.verification.setups import lattice

    cfl = SolverSettings().cfl if cfl is None else cfl
    a = AR * DX
    d = DA * a
    L, H = nx * DX, nz * DX
    cp = elastic.ElasticParams(youngs_modulus_mpa=E, poisson_ratio=NU, density_t_per_mm3=RHO).wave_speed
    t_load = NT * H / cp
    # bonesph's z points into the specimen: the top face is z ~ 0, the fixed base z ~ H
    punch = Indenter.flat(diameter_mm=2 * a, centre_xy=(0.5 * L, 0.5 * L), tip_z=0.0)
    xs = lattice(nx, nx, nz, DX)
    bottom = np.flatnonzero(xs[:, 2] > H - DX)
    lo = Loading(indenter=punch, indenter_speed_mm_s=d / t_load, ramp_time_s=0.02 * t_load, stop_offset_mm=d,
                 friction_coefficient=0.0, contact_stiffness_n_per_mm=stiffness_factor * E * DX,
                 contact_radius_mm=0.5 * DX, fixed=bottom)
    model, _ = _model(nx, nz, cfl=cfl, dtype=dtype, loading=lo, h_factor=h_factor)
    n = model.n
    r = np.hypot(xs[:, 0] - 0.5 * L, xs[:, 1] - 0.5 * L)
    n_top = int(((xs[:, 2] < DX) & (r <= a + 1e-9)).sum())
    a_eff = math.sqrt(n_top * DX**2 / math.pi)

    # warm-up: compile (or load from the cache) every loop on a small block
    w, _ = _model(6, 4, cfl=cfl, dtype=dtype, h_factor=h_factor, loading=replace(lo, indenter=Indenter.flat(
        diameter_mm=0.3, centre_xy=(0.3, 0.3), tip_z=0.0), fixed=np.arange(36)))
    ws = make_stepper(w, device=device)
    for _ in range(3):
        ws.step()
    ws.download()

    t0 = time.perf_counter()
    stp = make_stepper(model, device=device)
    st = stp.state
    steps_load = 0
    while st.indenter_offset_mm < d:
        stp.step()
        steps_load += 1
    # the hold, damped near the block's fundamental frequency (a quarter wave over H on a
    # fixed base: omega_1 = pi c / (2 H)); the damping's work is booked in the ledger
    damping = 0.5 * math.pi * cp / (2 * H)
    held = replace(model, settings=replace(model.settings, damping_per_s=damping))
    stp = Stepper(held, stp.download(), device, stp.workspace)
    t_hold = st.t + hold_transits * H / cp
    forces, steps_hold = [], 0
    while stp.state.t < t_hold:
        stp.step()
        steps_hold += 1
        forces.append(stp.state.indenter_force_n)
    st = stp.download()
    wall = time.perf_counter() - t0
    F = float(np.mean(forces[-max(1, len(forces) // 4):]))
    touching = np.abs(st.f_contact).sum(axis=1) > 0
    d_surf = float((st.x[touching, 2] - model.x0[touching, 2]).mean())
    e_star = E / (1 - NU**2)
    steps = steps_load + steps_hold
    return {"code": f"bonesph ({device})", "particles": n, "steps": steps, "steps_load": steps_load, "steps_hold": steps_hold,
            "wall_s": wall, "particle_steps_per_s": n * steps / wall, "force_n": F, "d_surf_mm": d_surf,
            "punch_mm": float(st.indenter_offset_mm), "a_eff_mm": a_eff, "n_top": n_top,
            "ratio": F / d_surf / (2 * a_eff * e_star), "ratio_punch_travel": F / d / (2 * a_eff * e_star),
            "dt_s": float(st.dt), "cfl": cfl, "dtype": dtype, "hold_transits": hold_transits,
            "stiffness_factor": stiffness_factor, "device": device}


def read_lammps_log(path: Path) -> dict:
    """The peer's row from its log.lammps: atoms, steps of both runs, loop times, F / F_bous."""
    text = Path(path).read_text()
    n = int(re.search(r"PARAMS N=(\d+)", text).group(1))
    loops = [(float(t), int(s)) for t, s in re.findall(r"Loop time of ([0-9.eE+-]+) on \d+ procs for (\d+) steps",
                                                       text)]
    wall = sum(t for t, _ in loops)
    steps = sum(s for _, s in loops)
    ratio = float(re.search(r"F/Fbous=([0-9.eE+-]+)", text).group(1))
    # the deck's Fbous is 2 a E* d with the nominal a; the table uses a_eff
    aeff = float(re.search(r"aeff=([0-9.eE+-]+)", text).group(1))
    a = float(re.search(r" a=([0-9.eE+-]+)", text).group(1))
    return {"code": "LAMMPS SMD", "particles": n, "steps": steps, "wall_s": wall,
            "particle_steps_per_s": n * steps / wall, "ratio": ratio * a / aeff}


def table(rows: list[dict]) -> str:
    lines = ["| code | particles | steps | wall | particle-steps/s | K / (2 a_eff E*) (FE 1.419) |",
             "|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r['code']} | {r['particles']:,} | {r['steps']:,} | {r['wall_s']:.1f} s | "
                     f"{r['particle_steps_per_s']:.2e} | {r['ratio']:.3f} |")
    return "\n".join(lines)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--hold-transits", type=float, default=3.0)
    ap.add_argument("--cfl", type=float, default=None, help="default: the solver's")
    ap.add_argument("--dtype", default="float64", choices=["float64", "float32"])
    ap.add_argument("--stiffness-factor", type=float, default=2.0)
    ap.add_argument("--device", default="cpu", choices=["cpu", "cuda"])
    ap.add_argument("--h-factor", type=float, default=None,
                    help="h / dx (default: the solver's 1.2, support 2.4 dx, 56 neighbours on this lattice; "
                         "1.005 gives LAMMPS's support of the deck, 2.01 dx, 32 neighbours)")
    ap.add_argument("--lammps-log", type=Path, default=None)
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    row = run_c1(hold_transits=args.hold_transits, cfl=args.cfl, dtype=args.dtype,
                 stiffness_factor=args.stiffness_factor, device=args.device, h_factor=args.h_factor)
    rows = [row]
    if args.lammps_log is not None:
        rows.insert(0, read_lammps_log(args.lammps_log))
    if args.json:
        print(json.dumps(rows, indent=1))
        return
    print(table(rows))
    print(f"\nbonesph: {row['steps_load']} loading + {row['steps_hold']} hold steps, dt {row['dt_s']:.3e} s, "
          f"force {row['force_n']:.4f} N, bone surface {row['d_surf_mm']:.5f} mm of the punch's "
          f"{row['punch_mm']:.5f} mm (K on the punch's travel: {row['ratio_punch_travel']:.3f})")
    if len(rows) == 2:
        lm = rows[0]
        print(f"bonesph / LAMMPS: {row['particle_steps_per_s'] / lm['particle_steps_per_s']:.2f}x in particle-steps "
              f"per second, {lm['wall_s'] / row['wall_s']:.2f}x in time to solution")


if __name__ == "__main__":
    main()

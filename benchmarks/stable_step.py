"""The Courant number at which the step goes unstable, measured: how much margin the
default cfl 0.3 leaves, on the material's wave-speed limit and on the contact spring's.

Each case starts from random particle velocities (1 mm/s) and runs 300 steps at the
stable step of ``cfl``; the kinetic energy after them over that after 3 steps is printed
(viscous cases decay to ~1e-2, undamped ones stay near 1; an unstable step grows it by
orders of magnitude, or stops the run with NaN: inf). Cases:

- block: an elastic 16 x 16 x 10 lattice, dx 0.1 mm (E 300 MPa, nu 0.3);
- bone: the throughput benchmark's bone-like specimen (20,000 particles, struts one to a
  few particles thick: the corrected kernel with its s_min regularisation);
- punch-K: the block with a flat punch pressed 0.01 mm into it and held, penalty
  stiffness K x E dx (K = 2: the verification cases; K = 8: the spring limits the step).

    python benchmarks/stable_step.py [--cases block bone punch-2 punch-8] [--av 1.0 0.0]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

CFLS = (0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9, 1.0)


def _model(case: str, cfl: float, av: float):
    from bonesph.sph.indenters import Indenter
    from bonesph.sph.materials import elastic
    from bonesph.sph.model import Loading, build_model
    from bonesph.sph.settings import SolverSettings
    from bonesph.verification.setups import lattice

    par = elastic.ElasticParams(youngs_modulus_mpa=300.0, poisson_ratio=0.3, density_t_per_mm3=1.8e-9)
    lo = Loading()
    if case == "bone":
        sys.path.insert(0, str(Path(__file__).parent))
        from throughput import bone_like

        dx = 0.1386
        x = bone_like(20_000, dx=dx)
    else:
        dx = 0.1
        x = lattice(16, 16, 10, dx)
        if case.startswith("punch-"):
            k = float(case.split("-")[1])
            lo = Loading(indenter=Indenter.flat(diameter_mm=0.8, centre_xy=(0.8, 0.8), tip_z=0.01),
                         contact_stiffness_n_per_mm=k * 300.0 * dx, contact_radius_mm=0.5 * dx,
                         fixed=np.flatnonzero(x[:, 2] > 0.9))
    s = SolverSettings(cfl=cfl, av_alpha=av)
    return build_model(x, spacing_mm=dx, materials=[("b", elastic, par, np.arange(len(x)))], settings=s,
                       loading=lo)


def ke_ratio(case: str, cfl: float, av: float, steps: int = 300) -> float:
    from bonesph.sph.solver import SolverError
    from bonesph.sph.step import make_stepper

    stp = make_stepper(_model(case, cfl, av))
    st = stp.edit()
    st.v[:] = np.random.default_rng(0).standard_normal(st.v.shape)
    ke0 = 1.0
    try:
        for k in range(steps):
            stp.step()
            if k == 2:
                ke0 = st.energy["kinetic"]
    except SolverError:
        return float("inf")
    ke = st.energy["kinetic"]
    return ke / ke0 if np.isfinite(ke) else float("inf")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cases", nargs="+", default=["block", "bone", "punch-2", "punch-8"])
    ap.add_argument("--av", nargs="+", type=float, default=[1.0, 0.0])
    args = ap.parse_args()
    print("| case | av_alpha | " + " | ".join(f"cfl {c}" for c in CFLS) + " |")
    print("|---|---|" + "---|" * len(CFLS))
    for case in args.cases:
        for av in args.av:
            cells = []
            for cfl in CFLS:
                r = ke_ratio(case, cfl, av)
                cells.append(f"{r:.2g}")
                if not np.isfinite(r) or r > 100:
                    break
            cells += ["-"] * (len(CFLS) - len(cells))
            print(f"| {case} | {av:g} | " + " | ".join(cells) + " |", flush=True)


if __name__ == "__main__":
    main()

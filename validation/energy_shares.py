"""Where each run's external work went, beside its forces (issue 17: the artificial
viscosity's share).

For each run folder (one with force_displacement.csv): the force at every mm after the
5 N re-zeroing (analysis.curve.processed_curve, as the studies score it), optionally over a
normalising force, and the shares of the external work in the energy ledger at the last
row: viscous (the Monaghan viscosity's dissipation), plastic, kinetic and friction (the
rest is elastic energy and the ledger's time-discretisation error).

    python validation/energy_shares.py RUN [RUN ...] [--norm 165.0] [--mm 10]

A quasi-static run dissipates its work in the bone (plastic) and at the tip (friction); a
viscous share of a quarter means a quarter of the work went into the numerical viscosity,
and the force carries a part that grows with the loading rate and the particle size.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

SHARES = ("viscous_mJ", "plastic_mJ", "kinetic_mJ", "friction_mJ")


def shares(folder: Path, mm: int) -> tuple[list[float], dict[str, float], float]:
    """(forces at 1..mm mm [N], the shares of the external work at the last row, its
    displacement [mm])."""
    from bonesph.analysis.curve import processed_curve
    from bonesph.experiment.records import read_force_log

    path = folder / "force_displacement.csv"
    if not path.exists():
        raise SystemExit(f"error: {path} does not exist: give run folders (each with force_displacement.csv)")
    log = read_force_log(path)
    ext = float(log["external_mJ"][-1]) if log["external_mJ"].size else 0.0
    if not ext > 0:
        raise SystemExit(f"error: {path} has no external work yet: the run has not loaded the bone")
    forces = [p["force_n"] for p in processed_curve(log["displacement_mm"], log["force_N"])["forces_at_mm"]][:mm]
    return forces, {k: float(log[k][-1]) / ext for k in SHARES}, float(log["displacement_mm"][-1])


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("runs", nargs="+", type=Path, help="run folders")
    ap.add_argument("--norm", type=float, default=1.0, help="divide the forces by this [N] (default 1: newtons)")
    ap.add_argument("--mm", type=int, default=10, help="forces at 1 .. this many mm")
    a = ap.parse_args(argv)
    width = max(len(str(r)) for r in a.runs)
    print(f"{'run':{width}s}  F at 1..{a.mm} mm" + (f" / {a.norm:g} N" if a.norm != 1.0 else " [N]")
          + "  |  shares of the external work: viscous plastic kinetic friction (at mm)")
    for run in a.runs:
        forces, s, d = shares(run, a.mm)
        print(f"{str(run):{width}s}  " + " ".join(f"{v / a.norm:6.2f}" for v in forces)
              + "  |  " + " ".join(f"{s[k]:.3f}" for k in SHARES) + f" ({d:.2f})")


if __name__ == "__main__":
    sys.exit(main())

"""The plastic zone under the indenter, by depth, from the snapshots of indentation runs:
the mean equivalent plastic strain of the bone particles that started inside the
indenter's cylinder, in depth bins below the indented face (reference positions), and the
share of them past a plastic strain. Made to compare one specimen at several particle
spacings: a softening law that localises in one-particle bands shows up as a lower mean
strain in a thinner band at the finer spacing.

    python validation/plastic_profile.py validation/convergence-twins-study/cases/specimen1-flat-pool{4,6,8}-seed0 \
        --snapshot 1 [--bins 0 1 2 3 4 5 6 8 12] [--over 0.05]
"""

from __future__ import annotations

import argparse
import json
import sys
import tomllib
from pathlib import Path

import numpy as np


def profile(case: Path, snapshot: int, bins: list[float], over: float) -> tuple[float, list[tuple[float, float, int]]]:
    """The snapshot's travel [mm] and, per depth bin, (mean plastic strain, share over ``over``, particles)."""
    from bonesph.io.vtk import read_vtp

    record = json.loads((case / "run.json").read_text())
    derived = record["derived"]
    axis = np.asarray(derived.get("indenter_axis", [0.0, 0.0, 1.0]), dtype=float)
    if not np.allclose(np.abs(axis), [0.0, 0.0, 1.0]):
        raise SystemExit(f"{case}: the indenter axis {axis.tolist()} is not z; this profile reads z depths only")
    centre = np.asarray(derived["indenter_centre_xy_mm"], dtype=float)
    radius = 0.5 * float(tomllib.loads((case / "case.toml").read_text()).get("indenter", {}).get("diameter_mm", 5.0))
    path = case / "snapshots" / f"snapshot_{snapshot:04d}.vtp"
    if not path.is_file():
        raise SystemExit(f"{path}: no such snapshot (the case's snapshots/ folder has "
                         f"{len(list((case / 'snapshots').glob('*.vtp')))})")
    x, fields = read_vtp(path)
    bone = fields["material_id"] == fields["material_id"].min()
    x0 = (x - fields["displacement_mm"])[bone]
    strain = fields["eq_plastic_strain"][bone]
    face = x0[:, 2].min() if axis[2] > 0 else x0[:, 2].max()
    depth = np.abs(x0[:, 2] - face)
    inside = np.hypot(x0[:, 0] - centre[0], x0[:, 1] - centre[1]) < radius
    rows = []
    for lo, hi in zip(bins[:-1], bins[1:]):
        m = inside & (depth >= lo) & (depth < hi)
        n = int(m.sum())
        rows.append((float(strain[m].mean()) if n else float("nan"), float((strain[m] > over).mean()) if n else
                     float("nan"), n))
    pvd = (case / "snapshots.pvd").read_text()
    travel = float(pvd.split('timestep="')[snapshot + 1].split('"')[0])
    return travel, rows


def energy_shares(case: Path, at_mm: list[float]) -> list[tuple[float, float, float, float]]:
    """At each displacement past the 5 N re-zeroing: (external work [mJ], plastic, viscous,
    kinetic shares of it) from force_displacement.csv."""
    from bonesph.experiment.records import read_force_log

    col = read_force_log(case / "force_displacement.csv")
    zero = col["displacement_mm"][np.argmax(col["force_N"] >= 5.0)]
    d = col["displacement_mm"] - zero
    out = []
    for mm in at_mm:
        j = int(np.argmin(np.abs(d - mm)))
        w = col["external_mJ"][j]
        out.append((w, col["plastic_mJ"][j] / w, col["viscous_mJ"][j] / w, col["kinetic_mJ"][j] / w))
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("cases", nargs="+", type=Path, help="case folders (with run.json, snapshots/)")
    ap.add_argument("--snapshot", type=int, default=1, help="snapshot index (snapshot_mm apart)")
    ap.add_argument("--bins", type=float, nargs="+", default=[0, 1, 2, 3, 4, 5, 6, 8, 12], help="depth bin edges [mm]")
    ap.add_argument("--over", type=float, default=0.05, help="plastic strain counted as crushed")
    ap.add_argument("--energy", type=float, nargs="*", default=None,
                    help="also the energy ledger at these displacements past the 5 N point [mm]")
    a = ap.parse_args(argv)
    head = " | ".join(f"{lo:g}-{hi:g}" for lo, hi in zip(a.bins[:-1], a.bins[1:]))
    print(f"mean equivalent plastic strain (share > {a.over:g}) of the bone under the indenter, by depth [mm]\n")
    print(f"| case | spacing [mm] | travel [mm] | {head} |")
    print("|---|---|---|" + "---|" * (len(a.bins) - 1))
    for case in a.cases:
        travel, rows = profile(case, a.snapshot, a.bins, a.over)
        spacing = json.loads((case / "run.json").read_text())["derived"]["spacing_mm"]
        cells = " | ".join(f"{m:.2f} ({s:.0%})" for m, s, _ in rows)
        print(f"| {case.name} | {spacing:.3f} | {travel:.1f} | {cells} |")
    if a.energy:
        print("\nexternal work [mJ] and its plastic / artificial-viscosity / kinetic shares, past the 5 N point\n")
        print("| case | " + " | ".join(f"{mm:g} mm" for mm in a.energy) + " |")
        print("|---|" + "---|" * len(a.energy))
        for case in a.cases:
            cells = " | ".join(f"{w:.0f}: {p:.0%} / {v:.0%} / {k:.0%}" for w, p, v, k in energy_shares(case, a.energy))
            print(f"| {case.name} | {cells} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())

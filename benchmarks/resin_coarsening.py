"""The coarse resin jacket against the study's resin particles: forces at every mm, wall
times, and the run's own noise from a half-speed reference.

    python benchmarks/study_config.py --specimens 1 4 --pool 8 --full OUT/k1
    python benchmarks/study_config.py --specimens 1 4 --pool 8 --resin-coarsening 2 --full OUT/k2
    python benchmarks/study_config.py --specimens 1 4 --pool 8 --speed-fraction 0.005 --full OUT/k1half
    python benchmarks/resin_coarsening.py OUT/k1 OUT/k2 [--noise OUT/k1half]

Each folder holds one run folder per case (``specimen1-flat``, ``specimen4-cone``) with
its summary.json. The table gives F at 2-10 mm of the reference (the first folder), the
other's relative difference, and, with ``--noise``, the half-speed run's difference from
the reference: the discretisation's own noise under a change that should not matter
(issue 16's yardstick where 3 % is below it).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

MM = range(2, 11)


def forces(folder: Path) -> dict[str, dict]:
    """{case: {"F": {mm: N}, "wall_min": .., "particles": .., "steps": ..}} of the run
    folders under ``folder``."""
    out = {}
    for s in sorted(folder.glob("*/summary.json")):
        d = json.loads(s.read_text())
        f = {int(round(p["displacement_mm"])): p["force_n"] for p in d["forces_at_mm"]}
        out[s.parent.name] = {"F": f, "wall_min": d["wall_s"] / 60, "particles": d["particles"],
                              "steps": d["steps"]}
    if not out:
        raise SystemExit(f"{folder}: no run folders with a summary.json (run benchmarks/study_config.py --full)")
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("reference", type=Path)
    ap.add_argument("other", type=Path)
    ap.add_argument("--noise", type=Path, default=None, help="a half-speed run of the reference's setup")
    a = ap.parse_args()
    ref, oth = forces(a.reference), forces(a.other)
    noise = forces(a.noise) if a.noise else {}
    for case in ref:
        if case not in oth:
            continue
        r, o = ref[case], oth[case]
        print(f"\n{case}: {r['particles']:,} -> {o['particles']:,} particles, {r['steps']:,} / {o['steps']:,} "
              f"steps, wall {r['wall_min']:.1f} -> {o['wall_min']:.1f} min ({r['wall_min'] / o['wall_min']:.1f}x)")
        print("| mm | " + " | ".join(str(m) for m in MM) + " | largest | mean |")
        print("|---" * (len(MM) + 3) + "|")
        rows = [("reference F [N]", [r["F"][m] for m in MM], None)]
        d = [o["F"][m] / r["F"][m] - 1 for m in MM]
        rows.append((f"{a.other.name} vs reference", d, d))
        if case in noise:
            dn = [noise[case]["F"][m] / r["F"][m] - 1 for m in MM]
            rows.append((f"{a.noise.name} (half speed) vs reference", dn, dn))
        for name, vals, rel in rows:
            if rel is None:
                print(f"| {name} | " + " | ".join(f"{v:.1f}" for v in vals) + " | | |")
            else:
                big = max(rel, key=abs)
                print(f"| {name} | " + " | ".join(f"{100 * v:+.1f} %" for v in vals)
                      + f" | {100 * big:+.1f} % | {100 * sum(abs(v) for v in rel) / len(rel):.1f} % |")


if __name__ == "__main__":
    main()

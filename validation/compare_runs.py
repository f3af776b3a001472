"""Force at each mm of two sets of runs of the same specimens (a model reduction's effect).

    python validation/compare_runs.py RUN_A RUN_B [--scale-a S] [--zero-force 5]
    python validation/compare_runs.py --a RUN [RUN ...] --b RUN [RUN ...]

Each RUN is a run folder (bonesph run / study cases/<name>); --scale-a multiplies run A's
raw forces first (the model's exact force similarity: E, f_y, f_r times s give s times
the force), then every curve is re-zeroed at the zero force and sampled every 1 mm. With
several runs on a side (the microstructure seeds of one specimen), that side's force at a
mm is the median over its runs that reach it, as `bonesph study` forms predicted_forces.csv,
and the table adds the side's 5-95 % spread.
"""

from __future__ import annotations

import argparse
import sys

import numpy as np

from bonesph.analysis.curve import processed_curve
from bonesph.experiment.records import read_force_log


def forces_at_mm(path: str, scale: float, zero_force: float) -> dict[float, float]:
    log = read_force_log(f"{path}/force_displacement.csv")
    p = processed_curve(log["displacement_mm"], scale * log["force_N"], zero_force_n=zero_force)
    return {q["displacement_mm"]: q["force_n"] for q in p["forces_at_mm"]}


def side(paths: list[str], scale: float, zero_force: float) -> dict[float, np.ndarray]:
    """Every run's force at each mm that all the side's runs reach."""
    curves = [forces_at_mm(p, scale, zero_force) for p in paths]
    common = set.intersection(*(set(c) for c in curves))
    return {d: np.array([c[d] for c in curves]) for d in sorted(common)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("runs", nargs="*", help="RUN_A RUN_B (one run a side)")
    ap.add_argument("--a", nargs="+", default=None, help="side A's runs (their median)")
    ap.add_argument("--b", nargs="+", default=None, help="side B's runs (their median)")
    ap.add_argument("--scale-a", type=float, default=1.0)
    ap.add_argument("--zero-force", type=float, default=5.0)
    a = ap.parse_args()
    if a.a is None and a.b is None and len(a.runs) == 2:
        runs_a, runs_b = [a.runs[0]], [a.runs[1]]
    elif a.a and a.b and not a.runs:
        runs_a, runs_b = a.a, a.b
    else:
        sys.exit("compare_runs: give two run folders, or --a RUN [RUN ...] --b RUN [RUN ...]")
    fa_all, fb_all = side(runs_a, a.scale_a, a.zero_force), side(runs_b, 1.0, a.zero_force)
    many = len(runs_a) > 1 or len(runs_b) > 1
    if many:
        print(f"A: median of {len(runs_a)} runs, B: median of {len(runs_b)} runs; spread = 5-95 % of the runs")
        print("| D [mm] | A [N] | A spread [N] | B [N] | B spread [N] | B - A [N] | (B - A) / A |")
        print("|---|---|---|---|---|---|---|")
    else:
        print("| D [mm] | A [N] | B [N] | B - A [N] | (B - A) / A |")
        print("|---|---|---|---|---|")
    rel = []
    for d in sorted(set(fa_all) & set(fb_all)):
        fa, fb = float(np.median(fa_all[d])), float(np.median(fb_all[d]))
        rel.append((d, (fb - fa) / fa))
        if many:
            sa = "-".join(f"{v:.1f}" for v in np.percentile(fa_all[d], [5, 95]))
            sb = "-".join(f"{v:.1f}" for v in np.percentile(fb_all[d], [5, 95]))
            print(f"| {d:g} | {fa:.1f} | {sa} | {fb:.1f} | {sb} | {fb - fa:+.1f} | {100 * (fb - fa) / fa:+.1f} % |")
        else:
            print(f"| {d:g} | {fa:.1f} | {fb:.1f} | {fb - fa:+.1f} | {100 * (fb - fa) / fa:+.1f} % |")
    band = [abs(r) for d, r in rel if 2.0 <= d <= 10.0]
    if band:
        print(f"\n2-10 mm: largest |B - A| / A {100 * max(band):.1f} %, mean {100 * np.mean(band):.1f} %")


if __name__ == "__main__":
    main()

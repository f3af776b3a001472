"""Force at each mm of two sets of runs of the same specimens (a model reduction's effect).

    python validation/compare_runs.py RUN_A RUN_B [--scale-a S] [--zero-force 5]
    python validation/compare_runs.py --a RUN [RUN ...] --b RUN [RUN ...]

Each RUN is a run folder (bonesph run / study cases/<name>); --scale-a multiplies run A's
raw forces first (the model's exact force similarity: E, f_y, f_r times s give s times
the force), then every curve is re-zeroed at the zero force and sampled every 1 mm. With
several runs on a side (the microstructure seeds of one specimen), that side's force at a
mm is the median over its runs that reach it, as `bonesph study` forms predicted_forces.csv,
and the table adds the side's 5-95 % spread. With --paired the two sides' runs are taken in
pairs, in the order given (the same microstructure seed under two models), and the table
gives each mm's median and range of the pairs' (B - A) / A: the model change's own effect,
without the seed-to-seed spread that the medians of two sets still carry.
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


def paired(runs_a: list[str], fa_all: dict, fb_all: dict) -> None:
    print(f"{len(runs_a)} pairs; (B - A) / A of each pair, its median and range over the pairs")
    print("| D [mm] | median | range | pairs within 10 % |")
    print("|---|---|---|---|")
    worst, per_pair = [], []
    for d in sorted(set(fa_all) & set(fb_all)):
        rel = (fb_all[d] - fa_all[d]) / fa_all[d]
        med = float(np.median(rel))
        print(f"| {d:g} | {100 * med:+.1f} % | {100 * rel.min():+.1f} to {100 * rel.max():+.1f} % | "
              f"{int((np.abs(rel) <= 0.10).sum())} of {rel.size} |")
        if 2.0 <= d <= 10.0:
            worst.append(abs(med))
            per_pair.append(np.abs(rel))
    if worst:
        each = np.max(per_pair, axis=0)
        print(f"\n2-10 mm: the median difference's largest {100 * max(worst):.1f} %, mean {100 * np.mean(worst):.1f} %; "
              f"each pair's largest: {', '.join(f'{100 * v:.1f}' for v in each)} %")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("runs", nargs="*", help="RUN_A RUN_B (one run a side)")
    ap.add_argument("--a", nargs="+", default=None, help="side A's runs (their median)")
    ap.add_argument("--b", nargs="+", default=None, help="side B's runs (their median)")
    ap.add_argument("--paired", action="store_true", help="--a and --b are pairs, in order: the pairs' differences")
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
    if a.paired:
        if len(runs_a) != len(runs_b):
            sys.exit(f"compare_runs --paired: {len(runs_a)} runs in --a and {len(runs_b)} in --b; give them in pairs")
        paired(runs_a, fa_all, fb_all)
        return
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

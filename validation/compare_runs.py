"""Force at each mm of two sets of runs of the same specimens (a model reduction's effect).

    python validation/compare_runs.py RUN_A RUN_B [--scale-a S] [--zero-force 5]

Each RUN is a run folder (bonesph run / study cases/<name>); --scale-a multiplies run A's
raw forces first (the model's exact force similarity: E, f_y, f_r times s give s times
the force), then both curves are re-zeroed at the zero force and sampled every 1 mm.
"""

from __future__ import annotations

import argparse

from bonesph.analysis.curve import processed_curve
from bonesph.experiment.records import read_force_log


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("run_a")
    ap.add_argument("run_b")
    ap.add_argument("--scale-a", type=float, default=1.0)
    ap.add_argument("--zero-force", type=float, default=5.0)
    a = ap.parse_args()
    curves = []
    for path, s in ((a.run_a, a.scale_a), (a.run_b, 1.0)):
        log = read_force_log(f"{path}/force_displacement.csv")
        p = processed_curve(log["displacement_mm"], s * log["force_N"], zero_force_n=a.zero_force)
        curves.append({q["displacement_mm"]: q["force_n"] for q in p["forces_at_mm"]})
    print("| D [mm] | A [N] | B [N] | B - A [N] | (B - A) / A |")
    print("|---|---|---|---|---|")
    for d in sorted(set(curves[0]) & set(curves[1])):
        fa, fb = curves[0][d], curves[1][d]
        print(f"| {d:g} | {fa:.1f} | {fb:.1f} | {fb - fa:+.1f} | {100 * (fb - fa) / fa:+.1f} % |")


if __name__ == "__main__":
    main()

"""Issue 17 item 5: the study's own configuration against the measured forces, and the
stress scale this model would need there.

    python validation/study_own.py validation/study-own-study [--measured ../shared/data/calibration_forces.csv]

Reads each complete case of the study folder (study_own.toml: specimens 1 and 4 at 0.139 mm,
the study's > 50 % rule and material), re-zeroes its curve at 5 N and prints, per mm, the
simulated and measured forces. The stress scale s is the one bonesph calibrate would find
in closed form (E, f_y and f_r times s give s times the force: the model is rate-independent
and its loading speed follows the wave speed, so the scaled run is the same run), minimising
the mean absolute percentage error over both specimens; its MAPE is printed with it.
"""

from __future__ import annotations

import argparse
import json
import re
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent


def main(argv: list[str] | None = None) -> int:
    from bonesph.analysis.agreement import read_forces
    from bonesph.analysis.curve import processed_curve
    from bonesph.experiment.calibrate import _best_scale, _score
    from bonesph.experiment.records import read_force_log

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("study", type=Path, help="the study folder of study_own.toml")
    ap.add_argument("--measured", type=Path, default=HERE.parent.parent / "shared" / "data" / "calibration_forces.csv")
    a = ap.parse_args(argv)
    measured = read_forces(a.measured)
    curves, rows = [], []
    for record in sorted(a.study.glob("cases/*/run.json")):
        if json.loads(record.read_text()).get("status") != "complete":
            continue
        case = record.parent
        m = re.match(r"specimen(\d+)-", case.name)
        if m is None:
            continue
        row = int(m.group(1))
        log = read_force_log(case / "force_displacement.csv")
        curves.append((row, log["displacement_mm"], log["force_N"]))
        rows.append((row, case.name))
    if not curves:
        print(f"{a.study}: no complete case under cases/", file=sys.stderr)
        return 2
    print("| specimen | D [mm] | simulated [N] | measured [N] | measured / simulated |")
    print("|---|---|---|---|---|")
    for (row, name), (_, d, f) in zip(rows, curves):
        sim = {round(p["displacement_mm"]): p["force_n"] for p in processed_curve(d, f)["forces_at_mm"]}
        sel = measured.specimen == row
        for dm, fm in zip(measured.displacement_mm[sel], measured.force_n[sel]):
            fs = sim.get(round(float(dm)))
            ratio = f"{fm / fs:.1f}" if fs else "-"
            print(f"| {row} ({name}) | {dm:g} | {fs if fs is not None else float('nan'):.1f} | {fm:.1f} | {ratio} |")
    s, err = _best_scale(curves, measured, 5.0)
    print(f"\nMAPE at the study's parameters: {_score(1.0, curves, measured, 5.0):.1f} %")
    print(f"closed-form stress scale: s = {s:.2f} (E {300 * s:.0f} MPa, f_y {5 * s:.1f} MPa), MAPE {err:.1f} %")
    return 0


if __name__ == "__main__":
    sys.exit(main())

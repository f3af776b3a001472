"""The quasi-static rate: forces and energies of one study's runs at several indenter
speeds (validation/rate.toml), each against the slowest run of its specimen.

    python benchmarks/quasi_static_rate.py validation/rate-study [--out benchmarks/results/quasi_static_rate]

Reads cases/<name>/force_displacement.csv and summary.json of every complete case named
``specimen<N>-<tip>-rate<R>`` (R: percent of the bone's P-wave speed), re-zeroes the
curves at the case's 5 N as the study does, and writes:

- ``<out>.md``: per specimen and rate, the steps and wall time, the force at every mm from
  1 to 10 and its difference to the slowest rate, the largest kinetic / internal energy
  (from the 5 N point on, the run's quasi-static check), the energy balance error;
- ``<out>.png``: the force curves, and kinetic over internal energy against depth.
"""

from __future__ import annotations

import argparse
import json
import re
from pathlib import Path

import numpy as np

NAME = re.compile(r"specimen(\d+)-(\w+)-rate(\d+(?:\.\d+)?)(?:-cfl([0-9.]+))?(?:-ramp([0-9.]+))?$")
#: the Courant number of cases without a -cfl suffix (rate.toml's), the ramp without -ramp [mm]
DEFAULT_CFL = 0.3
DEFAULT_RAMP = 0.1


def load(study: Path) -> dict:
    from bonesph.analysis.curve import processed_curve
    from bonesph.experiment.records import read_force_log

    runs: dict = {}
    for case in sorted((study / "cases").iterdir()):
        m = NAME.match(case.name)
        if not m or not (case / "summary.json").exists():
            continue
        s = json.loads((case / "summary.json").read_text())
        log = read_force_log(case / "force_displacement.csv")
        p = processed_curve(log["displacement_mm"], log["force_N"], zero_force_n=5.0)
        key = (float(m.group(3)), float(m.group(4) or DEFAULT_CFL), float(m.group(5) or DEFAULT_RAMP))
        runs.setdefault((int(m.group(1)), m.group(2)), {})[key] = {
            "summary": s, "log": log,
            "forces": {q["displacement_mm"]: q["force_n"] for q in p["forces_at_mm"]}}
    return runs


def label(key: tuple) -> str:
    """'1 %', '1 % cfl 0.4', '2 % ramp 1 mm' for a (rate, cfl, ramp) key."""
    rate, cfl, ramp = key
    return (f"{rate:g} %" + (f" cfl {cfl:g}" if cfl != DEFAULT_CFL else "")
            + (f" ramp {ramp:g} mm" if ramp != DEFAULT_RAMP else ""))


def table(runs: dict) -> str:
    out = [("| specimen | rate [% of c_p] | steps | wall [min] | F at 2 / 4 / 6 / 8 / 10 mm [N] | largest |dF| / "
            "F_slowest, 2-10 mm | KE / IE max (from 5 N) | balance error |"), "|---|---|---|---|---|---|---|---|"]
    for (spec, tip), by_rate in sorted(runs.items()):
        slow = by_rate[min(by_rate)]["forces"]
        for rate, r in sorted(by_rate.items()):
            s = r["summary"]
            f = r["forces"]
            dev = [abs(f[d] - slow[d]) / slow[d] for d in range(2, 11) if d in f and d in slow and slow[d] > 0]
            fs = " / ".join(f"{f.get(d, float('nan')):.1f}" for d in (2, 4, 6, 8, 10))
            ke = s["quasi_static"]["ke_over_ie_max"]
            out.append(f"| {spec} ({tip}) | {label(rate)} | {s['steps']:,} | {s['wall_s'] / 60:.1f} | {fs} | "
                       f"{100 * max(dev):.1f} % | {ke:.4f} | {s['energy_balance_error_rel']:+.1e} |")
    return "\n".join(out)


def per_mm(runs: dict) -> str:
    out = []
    for (spec, tip), by_rate in sorted(runs.items()):
        rates = sorted(by_rate)
        name = [label(r) for r in rates]
        out.append(f"\nSpecimen {spec} ({tip}): force [N] at every mm, and the difference to {name[0]}\n")
        out.append("| D [mm] | " + " | ".join(name) + " | " + " | ".join(f"{q} vs {name[0]}" for q in name[1:]) + " |")
        out.append("|---|" + "---|" * (2 * len(rates) - 1))
        slow = by_rate[rates[0]]["forces"]
        for d in range(1, 11):
            if d not in slow:
                continue
            vals = [by_rate[r]["forces"].get(d, float("nan")) for r in rates]
            diffs = [100 * (v - slow[d]) / slow[d] for v in vals[1:]]
            out.append(f"| {d} | " + " | ".join(f"{v:.1f}" for v in vals) + " | " +
                       " | ".join(f"{x:+.1f} %" for x in diffs) + " |")
    return "\n".join(out)


def plot(runs: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    n = len(runs)
    fig, axes = plt.subplots(2, n, figsize=(5.5 * n, 7.5), squeeze=False)
    for k, ((spec, tip), by_rate) in enumerate(sorted(runs.items())):
        for rate, r in sorted(by_rate.items()):
            log = r["log"]
            d = log["displacement_mm"]
            lab = label(rate)
            axes[0, k].plot(d, log["force_N"], lw=1.2, label=f"{lab} ({r['summary']['steps']:,} steps)")
            ie = np.maximum(log["internal_mJ"], 1e-12)
            ok = log["internal_mJ"] > 0
            axes[1, k].semilogy(d[ok], (log["kinetic_mJ"] / ie)[ok], lw=1.0, label=lab)
        axes[0, k].set(title=f"specimen {spec}, {tip} tip", xlabel="indenter travel [mm]", ylabel="force [N]")
        axes[0, k].legend(fontsize=8)
        axes[1, k].axhline(0.05, color="k", ls=":", lw=0.8, label="the run's kinetic limit 0.05")
        axes[1, k].set(xlabel="indenter travel [mm]", ylabel="kinetic / internal energy", ylim=(1e-5, 1))
        axes[1, k].legend(fontsize=8)
    fig.suptitle("The quasi-static rate: the indenter at 0.5-3 % of the bone's P-wave speed c_p (validation/rate.toml)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("study", type=Path)
    ap.add_argument("--out", type=Path, default=Path(__file__).parent / "results" / "quasi_static_rate")
    a = ap.parse_args()
    runs = load(a.study)
    if not runs:
        raise SystemExit(f"no complete specimen<N>-<tip>-rate<R> cases in {a.study / 'cases'}; run "
                         "bonesph study validation/rate.toml --out that folder first")
    text = ("# The quasi-static rate (benchmarks/quasi_static_rate.py)\n\n" + table(runs) + "\n" + per_mm(runs)
            + "\n")
    a.out.parent.mkdir(parents=True, exist_ok=True)
    a.out.with_suffix(".md").write_text(text)
    plot(runs, a.out.with_suffix(".png"))
    print(text)


if __name__ == "__main__":
    main()

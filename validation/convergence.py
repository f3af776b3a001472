"""Resolution objectivity: the forces of one study's runs at several particle spacings
(validation/convergence.toml) as ``convergence_forces.csv`` and a plot.

    python validation/convergence.py validation/convergence-study [--out validation/convergence_forces.csv]
        [--case OTHER_STUDY/cases/specimen1-flat-seed0 ...]

Reads every complete case ``specimen<N>-<tip>-pool<P>-seed<S>`` under cases/: the spacing
from its specimen file, the force at every 1 mm after the 5 N re-zeroing from its
summary. Writes the CSV (columns specimen, tip, spacing_mm, seed, displacement_mm,
force_N), the plot beside it (.png: force against displacement per specimen, one line
per spacing), and prints per specimen and spacing the seed-median force's difference to
the finest spacing at every mm from 2 to 10, its largest and its mean (the acceptance of
issue 17: the middle spacing within 10 % at every mm and 5 % on the mean, the coarsest
within 15 % and 8 %).
"""

from __future__ import annotations

import argparse
import json
import re
from pathlib import Path

import numpy as np

NAME = re.compile(r"specimen(\d+)-([a-z]+)(?:-pool(\d+))?-seed(\d+)")
HERE = Path(__file__).resolve().parent


def collect(study: Path, extra: tuple[Path, ...] = ()) -> list[tuple[int, str, float, int, float, float]]:
    """(specimen, tip, spacing_mm, seed, displacement_mm, force_N) of every complete case
    of the study folder and of the ``extra`` case folders (a reference made elsewhere, for
    example a prediction study's seed, named specimen<N>-<tip>-seed<S>)."""
    rows = []
    for case in sorted((study / "cases").iterdir()) + list(extra):
        m = NAME.fullmatch(case.name)
        if not m or not (case / "summary.json").exists():
            continue
        s = json.loads((case / "summary.json").read_text())
        # the run's record, so a case committed without its particle file reads the same
        spacing = float(json.loads((case / "run.json").read_text())["derived"]["spacing_mm"])
        tip = "sharp" if s["tip"] == "cone" else "flat"
        for p in s["forces_at_mm"]:
            rows.append((int(m.group(1)), tip, round(spacing, 5), int(m.group(4)), float(p["displacement_mm"]),
                         float(p["force_n"])))
    return rows


def write_csv(path: Path, rows, source: str) -> None:
    from bonesph.analysis.agreement import write_commented_csv

    write_commented_csv(path, ["specimen", "tip", "spacing_mm", "seed", "displacement_mm", "force_N"],
                        ([r[0], r[1], f"{r[2]:g}", r[3], f"{r[4]:g}", f"{r[5]:.4g}"] for r in rows),
                        f"python validation/convergence.py {source}: force at every 1 mm after the 5 N re-zeroing")


def medians(rows) -> dict:
    """{(specimen, tip): {spacing: {mm: seed-median force}}}."""
    out: dict = {}
    for spec, tip, h, _, d, f in rows:
        out.setdefault((spec, tip), {}).setdefault(h, {}).setdefault(d, []).append(f)
    return {k: {h: {d: float(np.median(fs)) for d, fs in by_d.items()} for h, by_d in v.items()}
            for k, v in out.items()}


def table(med: dict) -> str:
    lines = ["| specimen | spacing [mm] | F at 2 / 4 / 6 / 8 / 10 mm [N] | vs finest: largest | vs finest: mean |",
             "|---|---|---|---|---|"]
    for (spec, tip), by_h in sorted(med.items()):
        fine = by_h[min(by_h)]
        for h in sorted(by_h):
            f = by_h[h]
            dev = [(f[d] - fine[d]) / fine[d] for d in range(2, 11) if d in f and d in fine and fine[d] > 0]
            worst = f"{100 * max(dev, key=abs):+.1f} %" if dev and h != min(by_h) else "ref."
            mean = f"{100 * float(np.mean(np.abs(dev))):.1f} %" if dev and h != min(by_h) else "ref."
            fs = " / ".join(f"{f.get(d, float('nan')):.1f}" for d in (2, 4, 6, 8, 10))
            lines.append(f"| {spec} ({tip}) | {h:g} | {fs} | {worst} | {mean} |")
    return "\n".join(lines)


def plot(med: dict, path: Path, source: str = "") -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(med), figsize=(max(5.5 * len(med), 7.5), 4.4), squeeze=False)
    for ax, ((spec, tip), by_h) in zip(axes[0], sorted(med.items())):
        for h in sorted(by_h):
            d = sorted(by_h[h])
            ax.plot(d, [by_h[h][x] for x in d], "o-", ms=3, label=f"{h:.3f} mm particles")
        ax.set(title=f"specimen {spec}, {tip} tip", xlabel="displacement after 5 N [mm]", ylabel="force [N]")
        ax.legend(fontsize=8)
    fig.suptitle(f"Resolution objectivity: one parameter set at three particle spacings\n({source})", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("study", type=Path)
    ap.add_argument("--out", type=Path, default=HERE / "convergence_forces.csv")
    ap.add_argument("--case", type=Path, action="append", default=[],
                    help="also this case folder (specimen<N>-<tip>[-pool<P>]-seed<S>, the spacing from its run.json)")
    a = ap.parse_args()
    rows = collect(a.study, tuple(a.case))
    if not rows:
        raise SystemExit(f"no complete specimen<N>-<tip>-pool<P>-seed<S> cases in {a.study / 'cases'}: run "
                         "bonesph study validation/convergence.toml --out that folder first")
    write_csv(a.out, rows, str(a.study))
    med = medians(rows)
    plot(med, a.out.with_suffix(".png"), source=a.study.name)
    print(table(med))


if __name__ == "__main__":
    main()

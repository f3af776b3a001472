"""The same bone compressed at each particle spacing: does the fine model crush weaker?

    python validation/spacing_compression.py validation/convergence_twins.toml \
        --cases specimen1-flat-pool8-seed0 specimen1-flat-pool6-seed0 specimen1-flat-pool4-seed0 \
        [--size 4] [--strain 0.1] [--confined] [--out validation/spacing_compression.md]

Each named case of the study (one specimen and seed, one pooling each) is built as the
study builds it (the same voxels, its pooling, fill rule, measured partial-volume exponent
and material) and a central cube of its bone is compressed along z between frictionless
platens (`bonesph compress`, optionally with the side faces on rollers). The partial-volume
exponent k is measured per spacing on the modulus, so E_app agrees across spacings by
construction; the question (issue 17 item 1: the 0.139 mm model carries a quarter less
indentation force over the first millimetres) is whether the crush stress does too. The
table gives E_app and the stress at fixed strains; `<out stem>.png` draws the curves.
"""

from __future__ import annotations

import argparse
import csv
import sys
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
STRAINS = (0.005, 0.01, 0.02, 0.03, 0.05, 0.075, 0.1, 0.15, 0.2)


def main() -> None:
    from bonesph.experiment.assemble import build_specimen
    from bonesph.experiment.case import parse_case
    from bonesph.experiment.compression import compress_cube, write_compression
    from bonesph.experiment.study import expand_study, load_study

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("study", type=Path)
    ap.add_argument("--cases", nargs="+", required=True, help="the study's case names, one per spacing")
    ap.add_argument("--size", type=float, default=4.0, help="cube edge [mm]")
    ap.add_argument("--strain", type=float, default=0.1, help="final platen strain [-] (at most 0.2)")
    ap.add_argument("--confined", action="store_true", help="side faces on rollers (uniaxial strain)")
    ap.add_argument("--out", type=Path, default=HERE / "spacing_compression.md")
    a = ap.parse_args()
    _, cases = expand_study(load_study(a.study))
    by_name = {name: raw for name, _, raw in cases}
    missing = [n for n in a.cases if n not in by_name]
    if missing:
        sys.exit(f"spacing_compression: {a.study} has no case {', '.join(missing)} (it has {', '.join(by_name)})")
    rows, curves = [], []
    for name in a.cases:
        case = parse_case(by_name[name], source=name)
        spec = build_specimen(case)
        dx = float(np.asarray(spec.spacing_mm, float)[0])
        res = compress_cube(case, spec, size_mm=a.size, strain_end=a.strain, confined=a.confined)
        write_compression(a.out.parent / a.out.stem / name, res, title=f"{name}: {a.size:g} mm cube, dx {dx:.3f} mm")
        # the platens stop a hair short of strain_end (the strain excludes the penalty springs'
        # compliance): the last sample stands for the final strain
        at = [float(np.interp(e, res.strain, res.stress_mpa)) if e <= a.strain + 1e-12 else float("nan")
              for e in STRAINS]
        rows.append((name, dx, res.particles, res.bv_tv, res.modulus_mpa, res.yield_stress_mpa, at, res.seconds))
        curves.append((f"{dx:.3f} mm", res.strain, res.stress_mpa))
        print(f"{name}: dx {dx:.3f} mm, {res.particles} particles, BV/TV {res.bv_tv:.3f}, E_app "
              f"{res.modulus_mpa:.1f} MPa, stress at 2 / 5 / 10 % {at[2]:.3g} / {at[4]:.3g} / {at[6]:.3g} MPa "
              f"({res.seconds:.0f} s)", flush=True)
    shown = [i for i, e in enumerate(STRAINS) if e <= a.strain + 1e-12]
    with open(a.out.with_suffix(".csv"), "w", newline="", encoding="utf-8") as fh:
        w = csv.writer(fh)
        w.writerow(["case", "spacing_mm", "particles", "bv_tv", "E_app_MPa", "offset_yield_MPa",
                    *(f"stress_at_{100 * STRAINS[i]:g}pct_MPa" for i in shown), "seconds"])
        for r in rows:
            w.writerow([r[0], f"{r[1]:.4f}", r[2], f"{r[3]:.4f}", f"{r[4]:.4g}", f"{r[5]:.4g}",
                        *(f"{r[6][i]:.4g}" for i in shown), f"{r[7]:.0f}"])
    ref = rows[-1]
    mode = "confined (side faces on rollers)" if a.confined else "free sides"
    lines = [f"# {a.size:g} mm cube at each spacing, {mode}, to {100 * a.strain:g} % strain", "",
             f"`python validation/spacing_compression.py {' '.join(sys.argv[1:])}`", "",
             "| case | dx [mm] | particles | BV/TV | E_app [MPa] | "
             + " | ".join(f"stress at {100 * STRAINS[i]:g} % [MPa]" for i in shown) + " |",
             "|---|---|---|---|---|" + "---|" * len(shown)]
    for r in rows:
        cells = []
        for i in shown:
            rel = (r[6][i] / ref[6][i] - 1.0) if r is not ref and ref[6][i] > 0 else None
            cells.append(f"{r[6][i]:.3g}" + (f" ({100 * rel:+.0f} %)" if rel is not None else ""))
        lines.append(f"| {r[0]} | {r[1]:.3f} | {r[2]} | {r[3]:.3f} | {r[4]:.1f} | " + " | ".join(cells) + " |")
    lines += ["", f"In brackets: against the last case ({ref[0]})."]
    a.out.write_text("\n".join(lines) + "\n", encoding="utf-8")
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 4.2))
    for label, e, s in curves:
        ax.plot(100 * e, s, lw=1.3, label=label)
    ax.set_xlabel("platen strain [%]")
    ax.set_ylabel("stress [MPa]")
    ax.set_title(f"{a.size:g} mm cube, {mode}")
    ax.legend(title="particle spacing")
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(a.out.with_suffix(".png"), dpi=130)
    print(f"wrote {a.out}, {a.out.with_suffix('.csv')} and {a.out.with_suffix('.png')}")


if __name__ == "__main__":
    main()

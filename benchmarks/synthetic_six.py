"""Benchmark: synthetic bone for the six specimens of the reference study (run by hand).

For each row of ``../shared/data/specimens.csv`` this generates a block (default the
study's 10 x 10 x 20 mm at 0.03466 mm, 289 x 289 x 577 voxels) with
:func:`bonesph.specimen.synthetic.generate`, measures it whole (part of ``generate``),
and prints target against measured BV/TV, Tb.Th, Tb.Sp, Tb.N with the generation time
(fitting + full block + whole-block measurement + the optional one correction) and the
peak resident memory. Each specimen runs in a fresh child process, so the peak memory
(``resource.getrusage(RUSAGE_SELF).ru_maxrss`` in the child) is that specimen's alone.

Writes ``synthetic_six.csv`` and ``synthetic_six.md`` under ``--out``.

Usage::

    .venv/bin/python benchmarks/synthetic_six.py [--size 10 10 20] [--seed 0]
        [--specimens 1 2 3 4 5 6] [--out benchmarks/results]
"""

from __future__ import annotations

import argparse
import csv
import multiprocessing as mp
import resource
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
DEFAULT_CSV = REPO.parent / "shared" / "data" / "specimens.csv"

COLUMNS = [
    "specimen", "bv_tv_target_pct", "bv_tv_pct", "tb_th_target_mm", "tb_th_mm", "tb_th_err_pct",
    "tb_sp_target_mm", "tb_sp_mm", "tb_sp_err_pct", "tb_n_target_per_mm", "tb_n_per_mm",
    "generation_s", "fit_trials", "fit_s", "full_measure_s", "refit", "peak_rss_mb",
    "wavelength_mm", "shape", "ratio_reachable", "largest_cluster", "ok",
]


def _one(args: tuple) -> dict:
    """Child process: generate one specimen's block and report on it."""
    import warnings

    from bonesph.specimen.synthetic import generate, targets_from_specimens_csv

    table, specimen, size, voxel, seed = args
    t = targets_from_specimens_csv(table, specimen)
    t0 = time.perf_counter()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)  # unreachable ratio: reported in the table
        r = generate(t, size_mm=size, voxel_size_mm=voxel, seed=seed)
    gen_s = time.perf_counter() - t0
    m = r.measured
    fit = [x for x in r.trials if x["stage"] == "fit"]
    full = [x for x in r.trials if x["stage"] == "full"]
    th_err = 100 * (m.tb_th_mm / t.tb_th_mm - 1)
    sp_err = 100 * (m.tb_sp_mm / t.tb_sp_mm - 1)
    ok = abs(m.bv_tv - t.bv_tv) * 100 <= 0.5 and abs(th_err) <= 10 and abs(sp_err) <= 10
    return {
        "specimen": specimen, "bv_tv_target_pct": 100 * t.bv_tv, "bv_tv_pct": 100 * m.bv_tv,
        "tb_th_target_mm": t.tb_th_mm, "tb_th_mm": m.tb_th_mm, "tb_th_err_pct": th_err,
        "tb_sp_target_mm": t.tb_sp_mm, "tb_sp_mm": m.tb_sp_mm, "tb_sp_err_pct": sp_err,
        "tb_n_target_per_mm": t.tb_n_per_mm, "tb_n_per_mm": m.tb_n_per_mm,
        "generation_s": gen_s, "fit_trials": len(fit), "fit_s": sum(x["seconds"] for x in fit),
        "full_measure_s": sum(x["seconds"] for x in full), "refit": r.knobs["refit"],
        "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0,
        "wavelength_mm": r.knobs["wavelength_mm"], "shape": r.knobs["shape"],
        "ratio_reachable": r.knobs["ratio_reachable"],
        "largest_cluster": r.volume.metadata["largest_bone_cluster_fraction"], "ok": ok,
    }


def _fmt(v) -> str:
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, float):
        return f"{v:.3f}" if abs(v) < 10 else f"{v:.1f}"
    return str(v)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--table", type=Path, default=DEFAULT_CSV, help="specimens.csv (default ../shared/data)")
    ap.add_argument("--specimens", type=int, nargs="+", default=[1, 2, 3, 4, 5, 6])
    ap.add_argument("--size", type=float, nargs=3, default=[10.0, 10.0, 20.0], metavar=("X", "Y", "Z"))
    ap.add_argument("--voxel-size", type=float, default=0.03466)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", type=Path, default=REPO / "benchmarks" / "results")
    a = ap.parse_args(argv)

    rows = []
    ctx = mp.get_context("spawn")
    for sp in a.specimens:
        with ctx.Pool(1) as pool:  # fresh process per specimen: its own peak memory
            row = pool.apply(_one, ((a.table, sp, tuple(a.size), a.voxel_size, a.seed),))
        rows.append(row)
        print("  ".join(f"{k}={_fmt(row[k])}" for k in COLUMNS), flush=True)

    a.out.mkdir(parents=True, exist_ok=True)
    with open(a.out / "synthetic_six.csv", "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=COLUMNS)
        w.writeheader()
        w.writerows(rows)
    head = ["spec", "BV/TV % target", "BV/TV %", "Tb.Th target", "Tb.Th mm (err)", "Tb.Sp target",
            "Tb.Sp mm (err)", "Tb.N target", "Tb.N /mm", "gen s", "trials", "full measure s", "refit",
            "peak RSS MB", "lambda mm", "s", "largest cluster", "ok"]
    lines = [f"Synthetic bone, {a.size[0]:g} x {a.size[1]:g} x {a.size[2]:g} mm at {a.voxel_size:g} mm, "
             f"seed {a.seed}; gen s = fit + full block + whole-block measurement (+ correction).", "",
             "| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in rows:
        cells = [r["specimen"], f"{r['bv_tv_target_pct']:.2f}", f"{r['bv_tv_pct']:.2f}",
                 f"{r['tb_th_target_mm']:.2f}", f"{r['tb_th_mm']:.3f} ({r['tb_th_err_pct']:+.1f} %)",
                 f"{r['tb_sp_target_mm']:.2f}", f"{r['tb_sp_mm']:.3f} ({r['tb_sp_err_pct']:+.1f} %)",
                 f"{r['tb_n_target_per_mm']:.2f}", f"{r['tb_n_per_mm']:.2f}", f"{r['generation_s']:.0f}",
                 r["fit_trials"], f"{r['full_measure_s']:.0f}", _fmt(r["refit"]), f"{r['peak_rss_mb']:.0f}",
                 f"{r['wavelength_mm']:.3f}", f"{r['shape']:+.3f}", f"{r['largest_cluster']:.2f}", _fmt(r["ok"])]
        lines.append("| " + " | ".join(str(c) for c in cells) + " |")
    md = "\n".join(lines) + "\n"
    (a.out / "synthetic_six.md").write_text(md)
    print()
    print(md)
    print(f"wrote {a.out / 'synthetic_six.csv'} and {a.out / 'synthetic_six.md'}")
    return 0 if all(r["ok"] for r in rows) else 1


if __name__ == "__main__":
    sys.exit(main())

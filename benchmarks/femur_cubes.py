"""bonesph stiffness on the 127 real femoral cubes, against their published micro-FE stiffness.

Data: ../shared/data/femur_cubes (Deng et al., Adv Mater 2024, doi 10.1002/adma.202308149,
from Hazrati-Marangalou 2013, doi 10.4121/uuid:4ae59365-92f0-480b-a899-ade34bc84a00;
CC BY-NC 4.0). Not copied: read from ../shared.

Steps:
1. Threshold: for every global threshold T on the 0-127 grey scale, the voxel fraction
   f >= T of each cube against its published volFrac; the T with the smallest median
   error is used for all cubes (results/femur_threshold.md).
2. Every cube (or --limit N, --every K of them) through bonesph's stiffness pipeline for
   each kernel-correction setting, in parallel through Dask (one single-threaded worker
   per core, or --scheduler ADDRESS).
3. Table and plot: predicted vs published C11 C22 C33 C44 C55 C66 (Pearson r, median and
   spread of the ratio, the ratio's trend against volFrac), per setting
   (results/femur_cubes.md, results/femur_cubes.png, results/femur_cubes.csv).

Axes: the .mat arrays are read as [z, y, x] (MATLAB's first dimension = z); the
published axis 1 is MATLAB's first dimension, so published (1, 2, 3) = our (z, y, x) and
the Voigt terms map as ours (11, 22, 33, 23, 13, 12) = published (33, 22, 11, 12, 13, 23).

The voxel size of the cubes does not enter: the stiffness is normalised by the tissue
modulus and linear elasticity has no length scale. 1 mm is passed as a nominal size.

    python benchmarks/femur_cubes.py                       # all cubes, four settings
    python benchmarks/femur_cubes.py --every 4 --settings second_order
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import sys
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
DATA = HERE.parent.parent / "shared" / "data" / "femur_cubes"
RESULTS = HERE / "results"

# ours (x, y, z, yz, xz, xy) <- published Voigt index (0-based)
PERM = [2, 1, 0, 5, 4, 3]
SETTINGS = {
    # name: (kernel_correction, correction_min_singular, correction_order)
    "regularised": (True, 0.2, 1),   # the solver's default
    "exact": (True, 0.0, 1),         # full inverse wherever det(M) > 1e-3
    "none": (False, 0.2, 1),         # no correction
    "second_order": (True, 0.2, 2),  # quadratic fields exact (first order where it cannot fit): the default of bonesph stiffness
}
TERMS = ["C11", "C22", "C33", "C44", "C55", "C66"]


def published() -> dict[str, dict]:
    """name (XXXX_Y, the image's) -> {'vf': volFrac, 'C': 6x6 in our axes}."""
    out = {}
    with open(DATA / "stiffness.csv", newline="") as fh:
        for row in csv.DictReader(fh):
            P = np.array([float(row[f"C{i}"]) for i in range(36)]).reshape(6, 6) / float(row["contrast"])
            out[row["name"].replace("_b", "_")] = {"vf": float(row["volFrac"]), "C": P[np.ix_(PERM, PERM)]}
    return out


def load_cube(name: str) -> np.ndarray:
    from bonesph.io.readers import read_volume

    return read_volume(DATA / "images" / f"{name}.mat", voxel_size_mm=1.0, variable="f").data


def threshold_study(pub: dict, lo: int = 40, hi: int = 90) -> tuple[int, str]:
    """The global threshold that best reproduces volFrac, and a markdown report."""
    names = sorted(pub)
    fr = np.empty((len(names), hi - lo))
    for k, name in enumerate(names):
        hist = np.bincount(load_cube(name).ravel(), minlength=256)
        ge = hist[::-1].cumsum()[::-1] / hist.sum()  # fraction with f >= T
        fr[k] = ge[lo:hi]
    vf = np.array([pub[n]["vf"] for n in names])
    rel = (fr - vf[:, None]) / vf[:, None]
    med = np.median(np.abs(rel), axis=0)
    best = int(np.argmin(med))
    T = lo + best
    r = rel[:, best]
    worst = np.argsort(-np.abs(r))[:5]
    lines = [
        "# Femur cubes: the grey threshold that reproduces the published volFrac",
        "",
        f"Command: `python benchmarks/femur_cubes.py` (threshold step). {len(names)} cubes with a published row.",
        "",
        "| T (bone = f >= T, f in 0..127) | median abs rel. error | mean abs error (fraction) | within 1 % | within 5 % |",
        "|---|---|---|---|---|",
    ]
    for t in range(max(lo, T - 4), min(hi, T + 5)):
        rr = rel[:, t - lo]
        ae = np.abs(fr[:, t - lo] - vf)
        lines.append(f"| {t}{' (chosen)' if t == T else ''} | {100 * np.median(np.abs(rr)):.2f} % | {ae.mean():.4f} | "
                     f"{int((np.abs(rr) < 0.01).sum())} | {int((np.abs(rr) < 0.05).sum())} |")
    lines += ["", f"At T = {T}: largest errors " + ", ".join(f"{names[i]} {100 * r[i]:+.1f} %" for i in worst) + "."]
    flat = int(np.sum(np.ptp(fr, axis=1) < 0.01))
    lines += ["", f"The images are nearly two-level (0 and 127 with thin grey edges): for {flat} cubes the "
              f"bone fraction changes by less than 0.01 over T = {lo}..{hi - 1}, so T is pinned by the others."]
    return T, "\n".join(lines) + "\n"


def cube_task(name: str, threshold: int, setting: str, pool: int, bc: str, pooling: str,
              rtol: float = 1e-4) -> dict:
    """One cube, one setting (a Dask task; runs on one thread)."""
    import numba

    from bonesph.homogenization.sample import stiffness_of_volume
    from bonesph.io.readers import read_volume
    from bonesph.specimen.segmentation import Segmentation

    numba.set_num_threads(1)
    t0 = time.perf_counter()
    vol = read_volume(DATA / "images" / f"{name}.mat", voxel_size_mm=1.0, variable="f")
    corr, smin, order = SETTINGS[setting]
    r, prov = stiffness_of_volume(vol, Segmentation(lo=threshold, hi=255), pool=pool, pooling=pooling, bc=bc,
                                  kernel_correction=corr, min_singular=smin, correction_order=order, rtol=rtol)
    return {"name": name, "setting": setting, "C": r.C.tolist(), "E": r.E_apparent.tolist(), "n": r.particles,
            "bv_voxels": prov["bv_tv_voxels"], "seconds": time.perf_counter() - t0,
            "iterations": r.iterations}


def summarise(rows: list[dict], pub: dict, settings: list[str]) -> tuple[str, list]:
    from scipy import stats

    lines = ["| setting | term | n | Pearson r | median ratio | ratio IQR | ratio 5-95 % | slope of ratio vs volFrac |",
             "|---|---|---|---|---|---|---|---|"]
    table = []
    for s in settings:
        rs = [r for r in rows if r["setting"] == s]
        if not rs:
            continue
        vf = np.array([pub[r["name"]]["vf"] for r in rs])
        for k, term in enumerate(TERMS):
            pred = np.array([r["C"][k][k] for r in rs])
            ref = np.array([pub[r["name"]]["C"][k, k] for r in rs])
            ratio = pred / ref
            rr = stats.pearsonr(pred, ref).statistic if len(rs) > 2 else float("nan")
            slope = stats.linregress(vf, ratio).slope if len(rs) > 2 else float("nan")
            q = np.percentile(ratio, [5, 25, 50, 75, 95])
            lines.append(f"| {s} | {term} | {len(rs)} | {rr:.3f} | {q[2]:.3f} | {q[1]:.3f}-{q[3]:.3f} | "
                         f"{q[0]:.3f}-{q[4]:.3f} | {slope:+.2f} per unit volFrac |")
            table.append((s, term, len(rs), rr, q[2], q[1], q[3]))
    return "\n".join(lines) + "\n", table


def plot(rows: list[dict], pub: dict, settings: list[str], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(2, 4, figsize=(17, 8.5))
    colours = {"regularised": "tab:blue", "exact": "tab:green", "none": "tab:red", "second_order": "tab:purple"}
    for k, term in enumerate(TERMS):
        ax = axes.flat[k]
        hi = 0.0
        for s in settings:
            rs = [r for r in rows if r["setting"] == s]
            if not rs:
                continue
            pred = np.array([r["C"][k][k] for r in rs])
            ref = np.array([pub[r["name"]]["C"][k, k] for r in rs])
            hi = max(hi, pred.max(), ref.max())
            ax.scatter(ref, pred, s=10, alpha=0.7, color=colours[s], label=s)
        ax.plot([0, hi], [0, hi], "k--", lw=0.8, label="identity")
        ax.set_xlabel(f"published {term} / E_t (micro-FE)")
        ax.set_ylabel(f"bonesph {term} / E_t")
        ax.set_title(term)
        if k == 0:
            ax.legend(fontsize=8)
    ax = axes.flat[6]
    for s in settings:
        rs = [r for r in rows if r["setting"] == s]
        if rs:
            vf = np.array([pub[r["name"]]["vf"] for r in rs])
            ratio = np.array([np.mean([r["C"][k][k] / pub[r["name"]]["C"][k, k] for k in range(3)]) for r in rs])
            ax.scatter(vf, ratio, s=10, color=colours[s], label=s)
    ax.axhspan(0.8, 1.25, color="0.9", zorder=0, label="target 0.8-1.25")
    ax.set_xlabel("published volFrac")
    ax.set_ylabel("mean ratio C11..C33 (bonesph / published)")
    ax.legend(fontsize=8)
    ax = axes.flat[7]
    rs = [r for r in rows if r["setting"] == settings[0]]
    ax.scatter([pub[r["name"]]["vf"] for r in rs], [r["bv_voxels"] for r in rs], s=10)
    ax.plot([0, 0.5], [0, 0.5], "k--", lw=0.8)
    ax.set_xlabel("published volFrac")
    ax.set_ylabel("voxel BV/TV at the threshold")
    counts = ", ".join(f"{s} {sum(r['setting'] == s for r in rows)}" for s in settings)
    fig.suptitle(f"bonesph stiffness (SPH, KUBC, n = 2 partial pooling) vs published micro-FE, femoral cubes ({counts})")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--settings", default="second_order,regularised,exact,none")
    ap.add_argument("--every", type=int, default=1, help="use every K-th cube")
    ap.add_argument("--limit", type=int, default=None)
    ap.add_argument("--pool", type=int, default=2)
    ap.add_argument("--bc", default="kubc")
    ap.add_argument("--pooling", default="partial")
    ap.add_argument("--scheduler", default=None)
    ap.add_argument("--workers", type=int, default=None)
    ap.add_argument("--tag", default="", help="suffix of the result files")
    ap.add_argument("--rtol", type=float, default=1e-3,
                    help="CG tolerance (1e-3: C within 0.5 %% of 1e-4's, from above; measured on 1098_1)")
    ap.add_argument("--extra-every", type=int, default=8,
                    help="settings after the first run on every K-th cube of the selection")
    ap.add_argument("--summarise", action="store_true", help="only rebuild the tables from the saved results")
    args = ap.parse_args(argv)
    if not DATA.is_dir():
        print(f"{DATA} not found: the benchmark needs ../shared beside the checkout", file=sys.stderr)
        return 2
    sys.path.insert(0, str(HERE.parent))
    from bonesph.experiment.study import dask_client

    RESULTS.mkdir(exist_ok=True)
    pub = published()
    t0 = time.perf_counter()
    T, report = threshold_study(pub)
    (RESULTS / "femur_threshold.md").write_text(report)
    print(report)
    names = sorted(n for n in pub if (DATA / "images" / f"{n}.mat").exists())[:: args.every][: args.limit]
    settings = [s.strip() for s in args.settings.split(",")]
    os.environ.setdefault("NUMBA_NUM_THREADS", "1")
    tag = args.tag
    store = RESULTS / f"femur_cubes{tag}.jsonl"  # one line per finished cube: a killed run keeps them
    done = {}
    if store.exists():
        for line in store.read_text().splitlines():
            if line.strip():
                r = json.loads(line)
                done[(r["name"], r["setting"])] = r
    # order: every second cube of the first setting, the other settings, the rest; so a run
    # stopped early still has an even sample of the cubes
    first, rest = settings[0], settings[1:]
    order = ([(n, first) for n in names[::2]] + [(n, s) for s in rest for n in names[:: args.extra_every]] +
             [(n, first) for n in names[1::2]])
    todo = [t for t in order if t not in done]
    if not args.summarise and todo:
        client = dask_client(args.scheduler, args.workers)
        from dask.distributed import as_completed

        futs = [client.submit(cube_task, n, T, s, args.pool, args.bc, args.pooling, args.rtol, pure=False,
                              retries=1) for n, s in todo]
        with open(store, "a") as fh:
            for k, fut in enumerate(as_completed(futs), 1):
                r = fut.result()
                fh.write(json.dumps(r) + "\n")
                fh.flush()
                done[(r["name"], r["setting"])] = r
                print(f"[{k}/{len(futs)}] {r['name']} {r['setting']}: {r['n']} particles, {r['seconds']:.1f} s, "
                      f"C11..C33 {np.round(np.diag(np.array(r['C']))[:3], 4).tolist()}", flush=True)
        client.close()
    rows = list(done.values())
    wall = time.perf_counter() - t0
    text, _ = summarise(rows, pub, settings)
    per = np.array([r["seconds"] for r in rows])
    npart = np.array([r["n"] for r in rows])
    counts = {s: sum(r["setting"] == s for r in rows) for s in settings}
    md = [f"# bonesph stiffness vs published micro-FE (femur cubes{', ' + tag if tag else ''})", "",
          f"Command: `python benchmarks/{Path(__file__).name} {' '.join(argv or sys.argv[1:])}`", "",
          f"Cubes per setting: {counts}; threshold f >= {T}; pool {args.pool}, {args.pooling} "
          f"pooling, {args.bc}, nu 0.3, CG rtol {args.rtol:g}. Wall of this invocation {wall / 60:.1f} min; per cube and setting {np.median(per):.1f} s median "
          f"({per.min():.1f}-{per.max():.1f} s, one thread), {int(np.median(npart))} particles median "
          f"({npart.min()}-{npart.max()}).", "", text]
    (RESULTS / f"femur_cubes{tag}.md").write_text("\n".join(md))
    with open(RESULTS / f"femur_cubes{tag}.csv", "w", newline="") as fh:
        w = csv.writer(fh)
        # bonesph's predictions only: the published values stay in ../shared (their licence)
        w.writerow(["name", "setting", "bv_voxels", "particles", "seconds"] +
                   [f"pred_{t}" for t in TERMS] + ["E_x", "E_y", "E_z"])
        for r in sorted(rows, key=lambda r: (r["setting"], r["name"])):
            w.writerow([r["name"], r["setting"], f"{r['bv_voxels']:.5f}", r["n"],
                        f"{r['seconds']:.1f}"] + [f"{r['C'][k][k]:.6g}" for k in range(6)] +
                       [f"{e:.6g}" for e in r["E"]])
    plot(rows, pub, settings, RESULTS / f"femur_cubes{tag}.png")
    print("\n".join(md))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

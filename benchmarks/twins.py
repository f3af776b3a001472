"""Synthetic twins of the 127 real femoral cubes: is the generated bone as stiff as the real?

For every cube of ../shared/data/femur_cubes (Deng et al., Adv Mater 2024, doi
10.1002/adma.202308149, from Hazrati-Marangalou 2013, doi
10.4121/uuid:4ae59365-92f0-480b-a899-ade34bc84a00; CC BY-NC 4.0; read from ../shared,
never copied):

1. the real cube, segmented at f >= 63 (results/femur_threshold.md) with the 0.02 mm
   voxel the issue prescribes, is measured: BV/TV, Tb.Th, Tb.Sp, the MIL fabric (DA and
   its eigenvectors), Conn.D and SMI (bonesph.morphometry);
2. its twin is generated, seeds 0, 1, 2: same size (100^3 voxels) and voxel, matched to
   the cube's BV/TV, Tb.Th, Tb.Sp, fabric (eigenvalues and eigenvectors, so the main
   direction is the cube's own) and Conn.D; exactly what ``bonesph specimen synthetic
   --like`` does (the nodal model);
3. the twin goes through bonesph stiffness at its defaults (kubc, pool 2, partial
   pooling, second-order correction, CG rtol 1e-3) and is measured like the real cube.

The real cubes' stiffness at the same settings is read from results/femur_cubes.jsonl
(setting 'second_order', made by benchmarks/femur_cubes.py with CG rtol 1e-4; at 1e-3
the same cube's C agrees to 1e-6, the tolerance's bias being < 0.5 % from above).
Stiffness is normalised by the tissue modulus, so the voxel size does not enter it.

Results land one line per (cube, seed) in results/twins.jsonl as they finish; a rerun
skips what is there (resume). ``--summarise`` writes results/twins.md and twins.png.

    python benchmarks/twins.py --seeds 0            # one twin per cube (about 30 min, 2 workers)
    python benchmarks/twins.py --seeds 1,2 --every 6  # the seed spread on every 6th cube
    python benchmarks/twins.py --seeds 0,1,2        # all cubes at three seeds
    python benchmarks/twins.py --summarise
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
import traceback
from concurrent.futures import ProcessPoolExecutor, as_completed
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
DATA = HERE.parent.parent / "shared" / "data" / "femur_cubes"
RESULTS = HERE / "results"
OUT = RESULTS / "twins.jsonl"
VOXEL_MM = 0.02
THRESHOLD = 63
TERMS = ["C11", "C22", "C33", "C44", "C55", "C66"]


def real_stiffness() -> dict[str, np.ndarray]:
    """name -> 6x6 C of the real cube at bonesph stiffness's defaults (results/femur_cubes.jsonl)."""
    out = {}
    with open(RESULTS / "femur_cubes.jsonl") as fh:
        for line in fh:
            d = json.loads(line)
            if d["setting"] == "second_order":
                out[d["name"]] = np.array(d["C"])
    return out


def _morph(m) -> dict:
    return {"bv_tv": m.bv_tv, "tb_th_mm": m.tb_th_mm, "tb_sp_mm": m.tb_sp_mm, "da": m.da,
            "fabric_eigenvalues": list(m.fabric_eigenvalues), "fabric_eigenvectors": [list(r) for r in
                                                                                     m.fabric_eigenvectors],
            "conn_d_per_mm3": m.conn_d_per_mm3, "smi": m.smi}


def twin_task(name: str, seed: int, threads: int = 1) -> dict:
    """One cube, one seed: measure the real cube, make its twin, the twin's stiffness and morphometry."""
    import warnings

    import numba

    from bonesph.homogenization.sample import stiffness_of_volume
    from bonesph.io.readers import read_volume
    from bonesph.morphometry.metrics import measure
    from bonesph.specimen.segmentation import Segmentation
    from bonesph.specimen.synthetic import generate, targets_like

    numba.set_num_threads(threads)
    t0 = time.perf_counter()
    vol = read_volume(DATA / "images" / f"{name}.mat", voxel_size_mm=VOXEL_MM, variable="f")
    mask = vol.data >= THRESHOLD
    sp = vol.spacing_mm
    real = measure(mask, sp, architecture=True)
    rec = {"name": name, "seed": seed, "real": _morph(real)}
    try:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            targets = targets_like(real, conn_d=True)
            t1 = time.perf_counter()
            res = generate(targets, size_mm=tuple(n * VOXEL_MM for n in mask.shape[::-1]), voxel_size_mm=VOXEL_MM,
                           seed=seed)
            rec["generate_s"] = time.perf_counter() - t1
        rec["warnings"] = [str(w.message) for w in caught]
    except Exception as exc:  # an unreachable target is a result too
        rec["error"] = f"{type(exc).__name__}: {exc}"
        return rec
    twin = res.volume.data
    rec["twin"] = _morph(measure(twin, sp, architecture=True))
    rec["knobs"] = {k: v for k, v in res.knobs.items() if k != "stretch"}
    r, _ = stiffness_of_volume(res.volume, Segmentation(lo=1, hi=1, method="binary"))
    rec["C"] = r.C.tolist()
    rec["seconds"] = time.perf_counter() - t0
    return rec


def done_keys() -> set:
    if not OUT.exists():
        return set()
    keys = set()
    for line in OUT.read_text().splitlines():
        if line.strip():
            d = json.loads(line)
            keys.add((d["name"], d["seed"]))
    return keys


def run(seeds: list[int], workers: int, limit: int | None, every: int) -> None:
    real = real_stiffness()
    names = sorted(real)[::every]
    if limit:
        names = names[:limit]
    have = done_keys()
    # seed by seed, so a partial run covers all cubes once before the next seed
    todo = [(n, s) for s in seeds for n in names if (n, s) not in have]
    print(f"{len(todo)} twins to make ({len(have)} already in {OUT.name})", flush=True)
    t0 = time.perf_counter()
    with ProcessPoolExecutor(max_workers=workers) as pool:
        futs = {pool.submit(twin_task, n, s): (n, s) for n, s in todo}
        for k, fut in enumerate(as_completed(futs), 1):
            n, s = futs[fut]
            try:
                rec = fut.result()
            except Exception:
                rec = {"name": n, "seed": s, "error": traceback.format_exc(limit=3)}
            with open(OUT, "a") as fh:
                fh.write(json.dumps(rec) + "\n")
            el = time.perf_counter() - t0
            msg = rec.get("error", "")[:80]
            if "C" in rec:
                ratio = np.diag(rec["C"])[:3] / np.diag(real[n])[:3]
                msg = "twin/real C11 C22 C33 " + " ".join(f"{v:.2f}" for v in ratio)
            print(f"[{k}/{len(todo)} {el / 60:.1f} min] {n} seed {s}: {msg}", flush=True)


def anisotropy(C: np.ndarray) -> float:
    d = np.diag(C)[:3]
    return float(d.max() / d.min())


def summarise() -> str:
    from scipy import stats

    real = real_stiffness()
    rows = [json.loads(x) for x in OUT.read_text().splitlines() if x.strip()]
    ok = [r for r in rows if "C" in r]
    failed = [r for r in rows if "C" not in r]
    names = sorted({r["name"] for r in ok})
    seeds = sorted({r["seed"] for r in ok})
    lines = ["# Synthetic twins of the 127 femoral cubes: twin / real stiffness", "",
             "Command: `python benchmarks/twins.py --seeds " + ",".join(map(str, seeds)) + "` then `--summarise`. "
             f"{len(names)} cubes, {len(ok)} twins (seeds {', '.join(map(str, seeds))}), {len(failed)} failed. "
             "Both sides through bonesph stiffness at its defaults (kubc, pool 2, partial pooling, second-order "
             "correction); voxel 0.02 mm, real cubes segmented at f >= 63. Twins: "
             "`bonesph.specimen.synthetic.generate(targets_like(real, conn_d=True))` at its defaults: the nodal "
             "sheet model matched to BV/TV, Tb.Th, Tb.Sp, the MIL fabric (eigenvalues and eigenvectors; fabric "
             "match 'balanced': the MIL-matched stretch x 1.1) and Conn.D (the hole size). The earlier perforated model's run (fabric match "
             "'stiffness') is kept in twins_perforated.md.", ""]
    for seed in seeds:
        sub = [r for r in ok if r["seed"] == seed]
        med = [np.median([r["C"][k][k] / real[r["name"]][k][k] for r in sub]) for k in range(3)]
        lines.append(f"- seed {seed} alone ({len(sub)} cubes): median twin/real C11 {med[0]:.3f}, C22 {med[1]:.3f}, "
                     f"C33 {med[2]:.3f}")
    lines += ["", "All twins together:", ""]
    lines += ["| term | n | median twin/real | IQR | 5-95 % | Pearson r (twin vs real) |", "|---|---|---|---|---|---|"]
    table = {}
    for k, term in enumerate(TERMS):
        tw = np.array([r["C"][k][k] for r in ok])
        re = np.array([real[r["name"]][k][k] for r in ok])
        ratio = tw / re
        table[term] = (tw, re, ratio)
        q = np.percentile(ratio, [5, 25, 50, 75, 95])
        lines.append(f"| {term} | {len(ok)} | {q[2]:.3f} | {q[1]:.3f}-{q[3]:.3f} | {q[0]:.3f}-{q[4]:.3f} | "
                     f"{stats.pearsonr(tw, re)[0]:.3f} |")
    an_t = np.array([anisotropy(np.array(r["C"])) for r in ok])
    an_r = np.array([anisotropy(real[r["name"]]) for r in ok])
    lines += ["", f"Anisotropy (largest over smallest of C11, C22, C33): median real {np.median(an_r):.3f}, "
              f"twins {np.median(an_t):.3f} ({100 * (np.median(an_t) / np.median(an_r) - 1):+.1f} %); "
              f"Pearson r {stats.pearsonr(an_t, an_r)[0]:.3f}."]
    # seed-to-seed spread of C33
    spread = []
    for n in names:
        c = [r["C"][2][2] for r in ok if r["name"] == n]
        if len(c) > 1:
            spread.append(np.std(c, ddof=1) / np.mean(c))
    if spread:
        lines.append(f"Seed-to-seed spread of a twin's C33 (coefficient of variation over {len(seeds)} seeds): "
                     f"median {100 * np.median(spread):.1f} %, largest {100 * np.max(spread):.1f} % "
                     f"({len(spread)} cubes).")
    lines += ["", "| quantity | real median | twin median | median twin - real | median abs (twin - real) / real |",
              "|---|---|---|---|---|"]
    for key, label in (("bv_tv", "BV/TV"), ("tb_th_mm", "Tb.Th [mm]"), ("tb_sp_mm", "Tb.Sp [mm]"), ("da", "DA"),
                       ("conn_d_per_mm3", "Conn.D [1/mm^3]"), ("smi", "SMI")):
        a = np.array([r["real"][key] for r in ok])
        b = np.array([r["twin"][key] for r in ok])
        lines.append(f"| {label} | {np.median(a):.4g} | {np.median(b):.4g} | {np.median(b - a):+.3g} | "
                     f"{100 * np.median(np.abs(b - a) / np.abs(a)):.1f} % |")
    da_ok = np.mean([abs(r["twin"]["da"] - r["real"]["da"]) <= 0.05 for r in ok])
    th_ok = np.mean([abs(r["twin"]["tb_th_mm"] / r["real"]["tb_th_mm"] - 1) <= 0.1 for r in ok])
    sp_ok = np.mean([abs(r["twin"]["tb_sp_mm"] / r["real"]["tb_sp_mm"] - 1) <= 0.1 for r in ok])
    cd_ok = np.mean([abs(r["twin"]["conn_d_per_mm3"] / r["real"]["conn_d_per_mm3"] - 1) <= 0.2 for r in ok])
    lines += ["", f"Within the generator's tolerances: Tb.Th +-10 % {100 * th_ok:.0f} %, Tb.Sp +-10 % "
              f"{100 * sp_ok:.0f} %, DA +-0.05 {100 * da_ok:.0f} %, Conn.D +-20 % {100 * cd_ok:.0f} % of the twins."]
    gen = [r["generate_s"] for r in ok]
    lines.append(f"Generation time per twin (100^3 voxels, one worker of two): median {np.median(gen):.1f} s.")
    if failed:
        lines += ["", "Failed: " + "; ".join(f"{r['name']} seed {r['seed']}: {r.get('error', '')[:160]}"
                                             for r in failed)]
    _plot(table, an_t, an_r, ok)
    text = "\n".join(lines) + "\n"
    (RESULTS / "twins.md").write_text(text)
    return text


def _plot(table, an_t, an_r, ok) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    vf = np.array([r["real"]["bv_tv"] for r in ok])
    fig, ax = plt.subplots(1, 3, figsize=(15, 4.6))
    for term, colour in zip(TERMS[:3], ("tab:blue", "tab:orange", "tab:green")):
        tw, re, ratio = table[term]
        ax[0].loglog(re, tw, ".", color=colour, alpha=0.6, label=term)
        ax[1].plot(vf, ratio, ".", color=colour, alpha=0.6, label=term)
    from matplotlib.ticker import NullFormatter

    ax[0].xaxis.set_minor_formatter(NullFormatter())
    ax[0].yaxis.set_minor_formatter(NullFormatter())
    lim = [min(table["C33"][1].min(), table["C33"][0].min()) * 0.8, max(table["C11"][1].max(), 0.3)]
    ax[0].plot(lim, lim, "k-", lw=0.8)
    ax[0].set(xlabel="real cube C_ii / E_tissue", ylabel="twin C_ii / E_tissue", title="normal stiffness")
    ax[1].axhspan(0.9, 1.1, color="0.9")
    ax[1].axhline(1.0, color="k", lw=0.8)
    ax[1].set(xlabel="BV/TV", ylabel="twin / real", title="ratio against BV/TV (band: 0.9-1.1)")
    ax[2].plot(an_r, an_t, ".", alpha=0.6)
    m = max(an_r.max(), an_t.max()) * 1.05
    ax[2].plot([1, m], [1, m], "k-", lw=0.8)
    ax[2].set(xlabel="real anisotropy max/min C_ii", ylabel="twin anisotropy", title="anisotropy")
    for a in ax[:2]:
        a.legend()
    fig.tight_layout()
    fig.savefig(RESULTS / "twins.png", dpi=120)
    plt.close(fig)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seeds", default="0,1,2")
    ap.add_argument("--workers", type=int, default=max(1, min(2, os.cpu_count() or 1)))
    ap.add_argument("--limit", type=int, default=None)
    ap.add_argument("--every", type=int, default=1)
    ap.add_argument("--summarise", action="store_true")
    a = ap.parse_args()
    if not DATA.exists():
        print(f"no femur cubes at {DATA}", file=sys.stderr)
        return 2
    if not a.summarise:
        run([int(s) for s in a.seeds.split(",")], a.workers, a.limit, a.every)
    print(summarise())
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

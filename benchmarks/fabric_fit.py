"""The fabric of real femoral trabecular bone against its volume fraction: the default DA
of the study's six synthetic specimens (issue 15, item 5).

The study's specimens.csv gives BV/TV, Tb.Th and Tb.Sp but no fabric, so their twins
take DA from its trend over the 127 real femoral cubes of ../shared/data/femur_cubes
(Deng et al., Adv Mater 2024, doi 10.1002/adma.202308149, from Hazrati-Marangalou 2013,
doi 10.4121/uuid:4ae59365-92f0-480b-a899-ade34bc84a00; CC BY-NC 4.0; read from ../shared):
each cube segmented at f >= 63 with 0.02 mm voxels, measured with bonesph's MIL fabric,
Conn.D and SMI; a straight line DA = a + b BV/TV fitted by least squares (and Conn.D,
SMI against BV/TV reported beside it).

    python benchmarks/fabric_fit.py      # ~5 min; writes results/fabric_fit.csv, .md, .png
"""

from __future__ import annotations

import csv
import sys
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
DATA = HERE.parent.parent / "shared" / "data" / "femur_cubes"
RESULTS = HERE / "results"


def measure_all() -> list[dict]:
    from bonesph.io.readers import read_volume
    from bonesph.morphometry.metrics import measure

    rows = []
    names = sorted(p.stem for p in (DATA / "images").glob("*.mat"))
    for k, name in enumerate(names, 1):
        vol = read_volume(DATA / "images" / f"{name}.mat", voxel_size_mm=0.02, variable="f")
        m = measure(vol.data >= 63, vol.spacing_mm, architecture=True)
        main = np.abs(np.array(m.fabric_eigenvectors[0]))
        rows.append({"name": name, "bv_tv": m.bv_tv, "tb_th_mm": m.tb_th_mm, "tb_sp_mm": m.tb_sp_mm, "da": m.da,
                     "conn_d_per_mm3": m.conn_d_per_mm3, "smi": m.smi, "main_x": main[0], "main_y": main[1],
                     "main_z": main[2]})
        print(f"[{k}/{len(names)}] {name}: BV/TV {m.bv_tv:.3f} DA {m.da:.3f} Conn.D {m.conn_d_per_mm3:.0f}",
              flush=True)
    return rows


def main() -> int:
    if not DATA.exists():
        print(f"no femur cubes at {DATA}", file=sys.stderr)
        return 2
    out = RESULTS / "fabric_fit.csv"
    if out.exists() and "--remeasure" not in sys.argv:
        with open(out) as fh:
            rows = [{k: (v if k == "name" else float(v)) for k, v in r.items()} for r in csv.DictReader(fh)]
    else:
        rows = measure_all()
        with open(out, "w", newline="") as fh:
            w = csv.DictWriter(fh, fieldnames=list(rows[0]))
            w.writeheader()
            w.writerows(rows)
    bv = np.array([r["bv_tv"] for r in rows])
    da = np.array([r["da"] for r in rows])
    cd = np.array([r["conn_d_per_mm3"] for r in rows])
    smi = np.array([r["smi"] for r in rows])
    b, a = np.polyfit(bv, da, 1)
    res = da - (a + b * bv)
    r = np.corrcoef(bv, da)[0, 1]
    cb, ca = np.polyfit(bv, cd, 1)
    lines = ["# DA of real femoral trabecular bone against BV/TV (the six specimens' default fabric)", "",
             f"Command: `python benchmarks/fabric_fit.py`. {len(rows)} cubes, f >= 63, 0.02 mm voxels, "
             "bonesph morphometry's MIL fabric (256 directions), Conn.D and SMI.", "",
             f"- DA = {a:.4f} + {b:.4f} BV/TV (least squares; Pearson r {r:+.3f}; residual sd {res.std(ddof=2):.3f}; "
             f"BV/TV {bv.min():.3f}-{bv.max():.3f}). This is `bonesph.specimen.synthetic.specimen_da`.",
             f"- DA median {np.median(da):.3f} (IQR {np.percentile(da, 25):.3f}-{np.percentile(da, 75):.3f}).",
             f"- Conn.D = {ca:.1f} + {cb:.1f} BV/TV [1/mm^3] (r {np.corrcoef(bv, cd)[0, 1]:+.3f}); median "
             f"{np.median(cd):.1f}.",
             f"- SMI median {np.median(smi):.2f} (r with BV/TV {np.corrcoef(bv, smi)[0, 1]:+.3f}).",
             "", "The cubes' main direction (the longest mean intercept) in the cube axes, median |component|: "
             f"x {np.median([r['main_x'] for r in rows]):.2f}, y {np.median([r['main_y'] for r in rows]):.2f}, "
             f"z {np.median([r['main_z'] for r in rows]):.2f}. The study's blocks were cut along the femoral-neck "
             "axis and indented along it, so the six specimens' twins take their main direction along z."]
    (RESULTS / "fabric_fit.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(1, 2, figsize=(10, 4))
    ax[0].plot(bv, da, ".", alpha=0.7)
    xs = np.linspace(bv.min(), bv.max(), 10)
    ax[0].plot(xs, a + b * xs, "k-", label=f"DA = {a:.3f} + {b:.3f} BV/TV")
    ax[0].set(xlabel="BV/TV", ylabel="DA (MIL)", title="127 femoral cubes")
    ax[0].legend()
    ax[1].plot(bv, cd, ".", alpha=0.7)
    ax[1].set(xlabel="BV/TV", ylabel="Conn.D [1/mm^3]")
    fig.tight_layout()
    fig.savefig(RESULTS / "fabric_fit.png", dpi=120)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

"""Physical sense of a bone model: each specimen's apparent modulus and yield in uniaxial
compression (bonesph compress: a central cube between frictionless platens) against the
published relations for human femoral-neck trabecular bone, loaded along the neck axis as
the study's blocks were cut. A table, not a fit target.

    python validation/physical_sense.py validation/study_partial.toml [--size 5] [--rows 1 2 3 4 5 6]
        [--out validation/physical_sense.md]

Published relations (femoral neck, on-axis, wet apparent density rho_app [g/cm^3]):
- modulus: E = 6850 rho_app^1.49 MPa (Morgan, Bayraktar & Keaveny 2003, J Biomech 36:897;
  the pooled four-site fit is 8920 rho^1.83);
- compressive yield strain 0.85 +- 0.10 % (Morgan & Keaveny 2001, J Biomech 34:569), so a
  yield stress of about 0.0085 E.
rho_app = BV/TV x the model's tissue density (1.9 g/cm^3 by default; an assumption).
The model's BV/TV is its own (sum of phi V of the cube's particles over its volume).
"""

from __future__ import annotations

import argparse
import csv
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent


def neck_modulus_mpa(rho: float) -> float:
    """Morgan et al. 2003, femoral neck: E = 6850 rho^1.49 [MPa], rho_app [g/cm^3]."""
    return 6850.0 * rho ** 1.49


NECK_YIELD_STRAIN = 0.0085  # Morgan & Keaveny 2001, femoral neck, compression (SD 0.0010)


def _kept(folder: Path, a, confined: bool):
    """A compression this script wrote before into ``folder`` with the same cube, strain and
    confinement (a stopped run resumes past it; the material is not recorded there, so give a
    new --out for another study file), or None."""
    import json
    from types import SimpleNamespace

    path = folder / "compression.json"
    if not path.exists():
        return None
    rec = json.loads(path.read_text(encoding="utf-8"))
    last = (folder / "stress_strain.csv").read_text(encoding="utf-8").split()[-1]
    reached = float(last.split(",")[0])  # the last sample's platen strain, one sample short of the end
    if rec.get("cube_mm") != a.size or rec.get("confined") != confined or abs(reached - a.strain) > 0.02 * a.strain:
        return None
    print(f"kept: {folder} (delete it to compress again)", flush=True)
    return SimpleNamespace(**rec)


def main() -> None:
    from bonesph.experiment.assemble import bone_params, build_specimen
    from bonesph.experiment.bone_model import bone_section
    from bonesph.experiment.case import parse_case
    from bonesph.experiment.compression import compress_cube, write_compression
    from bonesph.experiment.study import expand_study, load_study

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("study", type=Path, help="a study file: its [base] (pooling, fill rule, material) per specimen")
    ap.add_argument("--rows", type=int, nargs="+", default=[1, 2, 3, 4, 5, 6])
    ap.add_argument("--size", type=float, default=5.0, help="cube edge [mm]")
    ap.add_argument("--strain", type=float, default=0.03, help="final platen strain [-] (at most 0.2)")
    ap.add_argument("--out", type=Path, default=HERE / "physical_sense.md")
    ap.add_argument("--confined", action="store_true",
                    help="also compress each cube with its side faces on rollers (uniaxial strain, as under an "
                         "indenter): its 0.2 %% offset stress against the unconfined yield")
    a = ap.parse_args()
    data = load_study(a.study)
    data.setdefault("study", {})["specimens"] = a.rows
    data["study"]["seeds"] = 1
    data.pop("cases", None)
    _, cases = expand_study(data)
    rows = []
    for name, row, raw in cases:
        case = parse_case(raw, source=name)
        folder = a.out.parent / a.out.stem / name
        res = _kept(folder, a, False)
        conf = _kept(folder.with_name(f"{name}-confined"), a, True) if a.confined else None
        if res is None or (a.confined and conf is None):
            spec = build_specimen(case)
            if res is None:
                res = compress_cube(case, spec, size_mm=a.size, strain_end=a.strain)
                write_compression(folder, res, title=f"{name}: {a.size:g} mm cube")
            if a.confined and conf is None:
                conf = compress_cube(case, spec, size_mm=a.size, strain_end=a.strain, confined=True)
                write_compression(folder.with_name(f"{name}-confined"), conf,
                                  title=f"{name}: {a.size:g} mm cube, confined")
        _, bpar = bone_params(bone_section(case))
        rho = res.bv_tv * bpar.density_t_per_mm3 * 1e9  # t/mm^3 -> g/cm^3
        e_pub = neck_modulus_mpa(rho)
        rows.append((row, res.bv_tv, rho, res.modulus_mpa, e_pub, res.yield_stress_mpa, NECK_YIELD_STRAIN * e_pub,
                     res.yield_strain, res.particles, res.seconds,
                     conf.modulus_mpa if conf else float("nan"), conf.yield_stress_mpa if conf else float("nan"),
                     res.ultimate_stress_mpa, conf.ultimate_stress_mpa if conf else float("nan")))
        print(f"specimen {row}: BV/TV {res.bv_tv:.3f}, E_app {res.modulus_mpa:.0f} MPa (Morgan 2003 neck "
              f"{e_pub:.0f}), yield {res.yield_stress_mpa:.2f} MPa at {100 * res.yield_strain:.2f} % "
              f"({res.seconds:.0f} s)", flush=True)
    head = ["specimen", "bv_tv_model", "rho_app_g_cm3", "E_app_MPa", "E_neck_Morgan2003_MPa", "yield_MPa",
            "yield_expected_MPa", "yield_strain", "particles", "seconds", "confined_modulus_MPa",
            "confined_offset_stress_MPa", "peak_stress_MPa", "confined_peak_stress_MPa"]
    with open(a.out.with_suffix(".csv"), "w", newline="", encoding="utf-8") as fh:
        w = csv.writer(fh)
        w.writerow(head)
        w.writerows([r[0], *(f"{v:.4g}" for v in r[1:8]), r[8], f"{r[9]:.0f}", f"{r[10]:.4g}", f"{r[11]:.4g}",
                     f"{r[12]:.4g}", f"{r[13]:.4g}"]
                    for r in rows)
    lines = [f"# Physical sense: compression of a {a.size:g} mm cube of each specimen to {100 * a.strain:g} % strain", "",
             f"`python validation/physical_sense.py {' '.join(sys.argv[1:])}`; study file {a.study.name}.", "",
             "| specimen | BV/TV (model) | rho_app [g/cm^3] | E_app [MPa] | E, Morgan 2003 neck [MPa] | ratio | "
             "yield [MPa] | 0.85 % x E_pub [MPa] | yield strain [%] (published 0.85 +- 0.10) | "
             f"peak stress to {100 * a.strain:g} % [MPa] |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r[0]} | {r[1]:.3f} | {r[2]:.3f} | {r[3]:.0f} | {r[4]:.0f} | {r[3] / r[4]:.2f} | "
                     f"{r[5]:.2f} | {r[6]:.2f} | {100 * r[7]:.2f} | {r[12]:.3g} |")
    if a.confined:
        lines += ["", "Confined (side faces on rollers: uniaxial strain, as in the bone under an indenter):", "",
                  "| specimen | constrained modulus [MPa] | 0.2 % offset stress [MPa] | over the unconfined yield | "
                  "peak stress [MPa] | over the unconfined peak |",
                  "|---|---|---|---|---|---|"]
        lines += [f"| {r[0]} | {r[10]:.0f} | {r[11]:.3g} | {r[11] / r[5]:.2f} | {r[13]:.3g} | {r[13] / r[12]:.2f} |"
                  for r in rows]
    a.out.write_text("\n".join(lines) + "\n", encoding="utf-8")
    print(f"wrote {a.out} and {a.out.with_suffix('.csv')}")


if __name__ == "__main__":
    main()

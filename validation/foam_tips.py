"""Cone against flat punch on a uniform crushable block (issue 17: where the calibration's
specimen ratio goes).

The twins' runs show the model's 55-degree cone pushing 0.74-1.0 of the flat punch's force
on the same bone past 5 mm (validation/tip_swap_crush_n0.toml). This takes the
microstructure away: a 10 x 10 x 20 mm block of identical partial-volume particles (bone
fraction phi_0, stress exponent k), the crushable bone with no densification and no
softening (f_r = f_y: an ideal crushing plateau), the rigid wall, both tips, friction as the
study's. For a uniform flank pressure p the cone's axial force is p A (1 + mu cot alpha)
(alpha the half angle, A the projected area); the flat punch's is sigma A plus its edge's
shear. The printout is each tip's force at every mm after the 5 N re-zeroing, over the
block's uniaxial crush stress times A, and their ratio.

    python validation/foam_tips.py [--spacing 0.4] [--phi 0.3] [--nu-p 0] [--tips flat cone]
        [--out validation/foam-tips]
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent


def uniform_block(spacing: float, phi: float, size=(10.0, 10.0, 20.0)):
    """A block of identical particles, every one of bone fraction phi (no resin)."""
    from bonesph.specimen.model import Specimen

    n = [int(round(s / spacing)) for s in size]
    k, j, i = np.meshgrid(*(np.arange(m) for m in n[::-1]), indexing="ij")
    ijk = np.stack([i.ravel(), j.ravel(), k.ravel()], axis=1).astype(np.int32)
    x = (ijk + 0.5) * spacing
    m = x.shape[0]
    return Specimen(positions=x, volumes=np.full(m, spacing ** 3), material_ids=np.zeros(m, np.uint8),
                    bone_fraction=np.full(m, phi, np.float32), lattice_index=ijk, spacing_mm=(spacing,) * 3,
                    bone_box_mm=((0.0, 0.0, 0.0), tuple(float(c * spacing) for c in n)),
                    provenance={"source": "validation/foam_tips.py", "uniform_bone_fraction": phi})


def main() -> None:
    from bonesph.analysis.curve import processed_curve
    from bonesph.experiment.case import parse_case
    from bonesph.experiment.records import read_force_log
    from bonesph.experiment.run import run_case
    from bonesph.io.specimen_file import save_specimen

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--spacing", type=float, default=0.4, help="particle spacing [mm]")
    ap.add_argument("--phi", type=float, default=0.3, help="every particle's bone fraction")
    ap.add_argument("--k", type=float, default=2.0, help="partial-volume exponent")
    ap.add_argument("--friction", type=float, default=0.15)
    ap.add_argument("--depth", type=float, default=8.0, help="indentation depth [mm]")
    ap.add_argument("--nu-p", type=float, default=0.0, help="plastic Poisson ratio of the crushable bone")
    ap.add_argument("--av-alpha", type=float, default=1.0, help="Monaghan viscosity, linear term (solver.av_alpha)")
    ap.add_argument("--av-reconstruct", action="store_true",
                    help="the viscosity on each pair's approach less its linear part (solver.av_reconstruct)")
    ap.add_argument("--speed-fraction", type=float, default=0.01,
                    help="indenter speed over the tissue's P-wave speed (loading.speed_fraction)")
    ap.add_argument("--diameter", type=float, default=5.0,
                    help="tip diameter [mm], below the block's 10 mm width (bonesph refuses a tip as wide)")
    ap.add_argument("--tips", nargs="+", default=["flat", "cone"], choices=["flat", "cone"])
    ap.add_argument("--out", type=Path, default=HERE / "foam-tips")
    a = ap.parse_args()
    a.out.mkdir(parents=True, exist_ok=True)
    spec_path = a.out / f"block_{a.spacing:g}mm_phi{a.phi:g}.h5"
    if not spec_path.exists():
        save_specimen(spec_path, uniform_block(a.spacing, a.phi))
    f_y = 93.37  # fitted_material_twins_crush_n0.toml; f_r = f_y: no softening
    bone = {"model": "crushable_bone", "youngs_modulus_mpa": 5602.0, "yield_stress_mpa": f_y,
            "residual_stress_mpa": f_y, "fracture_strain": 0.5, "densification_exponent": 0.0,
            "plastic_poisson_ratio": a.nu_p}
    sigma_c = f_y * a.phi ** a.k  # the block's uniaxial crush stress (the ellipse is normalised on it)
    area = math.pi * (a.diameter / 2) ** 2
    half = math.radians(27.5)
    curves = {}
    tag = (f"{a.spacing:g}mm_phi{a.phi:g}" + (f"_nup{a.nu_p:g}" if a.nu_p else "")
           + (f"_av{a.av_alpha:g}" if a.av_alpha != 1.0 else "") + ("_avrec" if a.av_reconstruct else "")
           + (f"_v{a.speed_fraction:g}" if a.speed_fraction != 0.01 else "")
           + (f"_d{a.diameter:g}" if a.diameter != 5.0 else ""))
    for tip in a.tips:
        case = parse_case({"name": f"foam-{tip}",
                           "specimen": {"source": "file", "path": str(spec_path), "jacket": "wall",
                                        "fill_rule": "partial", "partial_exponent": a.k},
                           "indenter": {"tip": tip, "diameter_mm": a.diameter, "vertex_angle_deg": 55.0,
                                        "friction": a.friction},
                           "loading": {"depth_mm": a.depth, "speed_fraction": a.speed_fraction},
                           "solver": {"av_alpha": a.av_alpha, "av_reconstruct": a.av_reconstruct},
                           "materials": {"bone": bone},
                           "output": {"sample_mm": 0.05, "density_mm": 2.0, "snapshot_mm": 4.0, "frame_mm": 1.0,
                                      "video": False}},
                          source=f"foam-{tip}")
        folder = a.out / f"{tip}_{tag}"
        if not (folder / "summary.json").exists():
            run_case(case, folder, resume=(folder / "checkpoint.h5").exists(), echo=print)
        log = read_force_log(folder / "force_displacement.csv")
        proc = processed_curve(log["displacement_mm"], log["force_N"])
        curves[tip] = np.array([p["force_n"] for p in proc["forces_at_mm"]])
    n = min(len(c) for c in curves.values())
    print(f"uniform block phi {a.phi:g}, k {a.k:g}, nu_p {a.nu_p:g}, spacing {a.spacing:g} mm: sigma_c A = "
          f"{sigma_c * area:.1f} N, 1 + mu cot(alpha) = {1 + a.friction / math.tan(half):.3f}")
    print("mm  " + "  ".join(f"{t}/(sigma_c A)" for t in curves) + ("  cone/flat" if len(curves) == 2 else ""))
    for j in range(n):
        row = [curves[t][j] / (sigma_c * area) for t in curves]
        extra = f"  {curves['cone'][j] / curves['flat'][j]:9.3f}" if len(curves) == 2 else ""
        print(f"{j + 1:2d}  " + "  ".join(f"{v:16.3f}" for v in row) + extra)


if __name__ == "__main__":
    main()

"""What the kernel-gradient correction does to the stiffness of thin struts.

Trabeculae are one to three particles thick at the study's resolution. Each strut here
is a square prism of w x w particles (w = 1..4) and 12 particles long, elastic (E = 300
MPa, nu = 0.3), compressed quasi-statically between frictionless platens (top layer
driven, bottom layer on rollers, sides free). Apparent modulus = platen force / (w dx)^2
per unit logarithmic strain of the gauge length; the exact answer is E for every w.

    python benchmarks/thin_struts.py            # prints a table, writes benchmarks/results/thin_struts.md
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from bonesph.sph.materials import elastic
from bonesph.verification.setups import compress_between_platens, quasi_static_settings


def apparent_modulus(w: int, correction: bool, nz: int = 12, dx: float = 0.1) -> float:
    par = elastic.ElasticParams(youngs_modulus_mpa=300.0, poisson_ratio=0.3, density_t_per_mm3=1.9e-9)
    eps_end = 0.005
    eps, sig = compress_between_platens(elastic, par, nxy=w, nz=nz, dx=dx, eps_end=eps_end, transits=80,
                                        settings=quasi_static_settings(kernel_correction=correction))
    sel = eps > 0.3 * eps_end
    return float(np.polyfit(eps[sel], sig[sel], 1)[0])


def main() -> None:
    rows = []
    for w in (1, 2, 3, 4, 6):
        t = time.perf_counter()
        e0 = apparent_modulus(w, False)
        e1 = apparent_modulus(w, True)
        rows.append((w, e0, e1, time.perf_counter() - t))
        print(f"w = {w}: E_app / E = {e0 / 300:.3f} uncorrected, {e1 / 300:.3f} corrected")
    md = ["| strut width [particles] | E_app/E uncorrected | E_app/E corrected |", "|---|---|---|"]
    md += [f"| {w} | {e0 / 300:.3f} | {e1 / 300:.3f} |" for w, e0, e1, _ in rows]
    out = Path(__file__).parent / "results" / "thin_struts.md"
    out.parent.mkdir(exist_ok=True)
    out.write_text("Apparent modulus of thin struts under uniaxial compression (benchmarks/thin_struts.py)\n\n"
                   + "\n".join(md) + "\n")
    print("\n".join(md))


if __name__ == "__main__":
    main()

"""What each stabilisation parameter does to the verification cases.

Runs a subset of ``bonesph verify --quick`` cases with one setting changed at a time
(bonesph.verification.setups.OVERRIDES) and prints the relative errors side by side.

    python benchmarks/stabilisation.py [--cases p_wave softened_law energy_balance oscillating_plate]
"""

from __future__ import annotations

import argparse
from pathlib import Path

VARIANTS = {
    "defaults (as each case sets them)": {},
    "kernel_correction off": {"kernel_correction": False},
    "av_alpha 1.0 (viscosity on everywhere)": {"av_alpha": 1.0},
    "av_alpha 0 (viscosity off everywhere)": {"av_alpha": 0.0},
    "artificial_stress_eps 0.3": {"artificial_stress_eps": 0.3},
    "xsph_eps 0.5": {"xsph_eps": 0.5},
}


def main() -> None:
    from bonesph.verification import setups
    from bonesph.verification.framework import run_cases

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cases", nargs="+", default=["p_wave", "softened_law", "energy_balance", "oscillating_plate"])
    args = ap.parse_args()
    table: dict[str, dict[str, str]] = {}
    for label, over in VARIANTS.items():
        setups.OVERRIDES.clear()
        setups.OVERRIDES.update(over)
        try:
            results = run_cases(args.cases, quick=True)
            table[label] = {r.name: f"{r.rel_error:+.3g}{'' if r.passed else ' FAIL'}" for r in results}
        except Exception as exc:  # noqa: BLE001 - an unstable variant is a result too
            table[label] = {"error": f"{type(exc).__name__}: {str(exc)[:80]}"}
        print(label, table[label], flush=True)
    setups.OVERRIDES.clear()
    names = sorted({k for row in table.values() for k in row})
    lines = ["| variant | " + " | ".join(names) + " |", "|---" * (len(names) + 1) + "|"]
    for label, row in table.items():
        lines.append(f"| {label} | " + " | ".join(row.get(k, "") for k in names) + " |")
    out = Path(__file__).parent / "results" / "stabilisation.md"
    out.write_text("Relative error of each verification quantity (benchmarks/stabilisation.py)\n\n"
                   + "\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()

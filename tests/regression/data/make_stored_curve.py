"""Write the stored force-displacement curve that tests/regression/test_stored_curve.py
compares with.

The case: a flat 0.8 mm rod pushed 0.3 mm (from contact) into a synthetic 2.1 mm block
of trabecular bone (BV/TV 25 %, Tb.Th 0.22 mm, Tb.Sp 0.45 mm, seed 3; the study's
0.1386 mm particle spacing) in a one-layer resin jacket, through
:func:`bonesph.experiment.run.run_case`: the whole pipeline from the generated bone to
the force log, about 1,750 particles and 1,000 steps.

The committed ``stored_curve_flat.csv`` was made at commit eb42b19 (issue 16's time step:
cfl 0.4, the contact spring's limit). Before, it was made at 567f4b2 (the last commit
before the execution-layer refactor, bonesph.sph.step), so that the test showed the
refactor did not move the forces; a checkout is compared the same way::

    git worktree add ../base 567f4b2
    NUMBA_CACHE_DIR=/tmp/numba-base .venv/bin/python tests/regression/data/make_stored_curve.py \\
        --checkout ../base

Without ``--checkout`` it runs the installed bonesph (the current code). ``--out``
defaults to the committed file: give another path to compare a checkout by hand, and
overwrite the committed curve only on purpose (a deliberate change of the forces), saying
so in the commit.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
from pathlib import Path

HERE = Path(__file__).resolve().parent
STORED_CSV = HERE / "stored_curve_flat.csv"

#: the case, as a case file's sections (run_case's input in both the old and the new code)
CASE = {
    "name": "stored-flat",
    "specimen": {"source": "synthetic", "bv_tv": 0.25, "tb_th_mm": 0.22, "tb_sp_mm": 0.45,
                 "size_mm": [2.1, 2.1, 2.1], "resin_mm": 0.14, "seed": 3},
    "indenter": {"tip": "flat", "diameter_mm": 0.8},
    "loading": {"depth_mm": 0.3, "depth_from": "contact"},
    "output": {"density_mm": 0.3, "snapshot_mm": 0.3, "frame_mm": 0.3, "checkpoint_mm": 0.3, "video": False},
}

COLUMNS = ("step", "displacement_mm", "force_N")


def use_checkout(root: str | Path) -> None:
    """Import bonesph from the checkout at ``root`` in what follows (the editable
    install's finder would win over sys.path, so it is dropped; as
    benchmarks/throughput.py does). Call it before bonesph is first imported."""
    sys.meta_path = [f for f in sys.meta_path if "editable" not in repr(f)]
    sys.path.insert(0, str(Path(root).resolve()))


def run_curve(out: str | Path) -> tuple[dict, dict]:
    """Run the case into the folder ``out``.

    Returns:
        (summary, curve): run_case's summary, and the force log's step,
        displacement_mm [mm] (indenter travel) and force_N [N] columns as arrays.
    """
    from bonesph.experiment.case import parse_case
    from bonesph.experiment.records import read_force_log
    from bonesph.experiment.run import run_case

    summary = run_case(parse_case(CASE, source="stored curve"), out, echo=lambda m: None, progress=False)
    log = read_force_log(Path(out) / "force_displacement.csv")
    return summary, {c: log[c] for c in COLUMNS}


def read_stored(path: str | Path = STORED_CSV) -> tuple[dict, dict]:
    """The stored curve: (header facts, columns) from a file :func:`write_stored` wrote."""
    import numpy as np

    facts = {}
    lines = Path(path).read_text(encoding="utf-8").splitlines()
    for ln in lines:
        if ln.startswith("# ") and ": " in ln:
            k, v = ln[2:].split(": ", 1)
            facts[k] = v
    body = [ln for ln in lines if ln and not ln.startswith("#")]
    assert tuple(body[0].split(",")) == COLUMNS, body[0]
    arr = np.array([ln.split(",") for ln in body[1:]], dtype=np.float64)
    return facts, {c: arr[:, k] for k, c in enumerate(COLUMNS)}


def write_stored(path: str | Path, summary: dict, curve: dict, *, commit: str) -> None:
    import bonesph

    lines = ["# stored force-displacement curve of tests/regression/data/make_stored_curve.py CASE",
             f"# commit: {commit}",
             f"# bonesph: {bonesph.__version__}",
             f"# particles: {summary['particles']}",
             f"# steps: {summary['steps']}",
             f"# peak_force_n: {summary['peak_force_n']!r}",
             "# columns: step, indenter travel [mm], indenter force [N] (the run's force log)",
             ",".join(COLUMNS)]
    for s, d, f in zip(*(curve[c] for c in COLUMNS)):
        lines.append(f"{int(s)},{float(d)!r},{float(f)!r}")
    Path(path).write_text("\n".join(lines) + "\n", encoding="utf-8")


def _commit(root: Path) -> str:
    try:
        return subprocess.run(["git", "-C", str(root), "rev-parse", "--short", "HEAD"], capture_output=True,
                              text=True, check=True).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return "unknown"


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--checkout", type=Path, help="run the bonesph of this checkout (e.g. ../base at 567f4b2)")
    p.add_argument("--out", type=Path, default=STORED_CSV, help="CSV to write")
    args = p.parse_args(argv)
    if args.checkout is not None:
        use_checkout(args.checkout)
    import bonesph

    root = Path(bonesph.__file__).resolve().parents[1]
    with tempfile.TemporaryDirectory() as tmp:
        summary, curve = run_curve(Path(tmp) / "run")
    write_stored(args.out, summary, curve, commit=_commit(root))
    print(f"{args.out}: {len(curve['step'])} samples, peak {summary['peak_force_n']:.6g} N, "
          f"{summary['particles']} particles, {summary['steps']} steps (bonesph from {root}, {_commit(root)})")


if __name__ == "__main__":
    main()

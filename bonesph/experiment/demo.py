"""``bonesph demo``: the built-in default case, the study's experiment scaled down.

The study (Kulper et al. 2017) pushed 5 mm rods, flat-ended and 55-degree conical, 10 mm
into 10 x 10 x 20 mm blocks of trabecular bone jacketed in resin. The demo scales the
block and the indenter by 0.4 so that both runs finish in minutes on a laptop:

- bone: a synthetic 4 x 4 x 8 mm block with the morphometry of the study's specimen 1
  (BV/TV 17.88 %, Tb.Th 0.22 mm, Tb.Sp 0.54 mm; the trabeculae keep their real size,
  so the block holds fewer of them), pooled to the study's 0.1386 mm particle spacing;
- resin jacket: one particle layer (0.14 mm; the study's model had about 0.75 mm);
- indenters: 2 mm rods, flat and 55-degree conical, friction 0.15, 4 mm deep;
- material: the study's calibrated softened von Mises bone (SPEC section 3);
- the re-zeroing force scales with the indenter's area: 5 N x (2/5)^2 = 0.8 N.

It writes ``flat/`` and ``cone/`` run folders (see bonesph.experiment.run), the
specimen, and ``comparison.png`` (both force curves and both final compaction maps)
with ``demo_summary.json``.
"""

from __future__ import annotations

import json
import time
from pathlib import Path
from typing import Callable

import numpy as np

__all__ = ["run_demo", "demo_case", "DEMO_SCALE"]

#: Length scale of the demo relative to the study.
DEMO_SCALE = 0.4


def demo_case(tip: str, *, scale: float = DEMO_SCALE, depth_mm: float | None = None, resin_mm: float = 0.14,
              seed: int = 0):
    """The demo's case for a 'flat' or 'cone' tip (the study's geometry times ``scale``)."""
    from bonesph.experiment.case import parse_case

    d = 5.0 * scale
    depth = depth_mm if depth_mm is not None else 10.0 * scale
    data = {
        "name": f"demo-{tip}",
        "specimen": {"source": "synthetic", "bv_tv": 0.1788, "tb_th_mm": 0.22, "tb_sp_mm": 0.54,
                     "size_mm": [10.0 * scale, 10.0 * scale, 20.0 * scale], "seed": seed, "pool": 4,
                     "resin_mm": resin_mm},
        "indenter": {"tip": tip, "diameter_mm": d, "vertex_angle_deg": 55.0, "friction": 0.15},
        "loading": {"depth_mm": depth,
                    "zero_force_n": 5.0 * scale**2},
        "output": {"density_mm": min(2.0, 0.5 * depth), "snapshot_mm": 0.5, "frame_mm": 0.1},
    }
    return parse_case(data, source="demo")


def run_demo(out: str | Path, *, echo: Callable[[str], None] = print, device: str = "cpu",
             scale: float = DEMO_SCALE, depth_mm: float | None = None) -> dict:
    """Build the demo specimen, run the flat and the conical indentation, compare them.

    Returns:
        The summary written to ``out/demo_summary.json``.
    """
    from bonesph.experiment.assemble import build_specimen, precheck
    from bonesph.experiment.figures import plot_comparison
    from bonesph.experiment.records import read_force_log
    from bonesph.io.jsonio import write_json
    from bonesph.experiment.run import run_case
    from bonesph.io.progress import progress_reporter
    from bonesph.io.specimen_file import load_specimen, save_specimen

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    cases = {tip: demo_case(tip, scale=scale, depth_mm=depth_mm) for tip in ("flat", "cone")}
    for c in cases.values():
        precheck(c)
    spec_path = out / "specimen.h5"
    if spec_path.exists():
        spec = load_specimen(spec_path)
    else:
        c = cases["flat"]
        s = c.specimen
        echo(f"demo: synthetic {s.size_mm[0]:g} x {s.size_mm[1]:g} x {s.size_mm[2]:g} mm block with specimen 1's "
             f"morphometry (BV/TV {100 * s.bv_tv:.2f} %, Tb.Th {s.tb_th_mm} mm, Tb.Sp {s.tb_sp_mm} mm)")
        with progress_reporter("generating bone") as update:
            spec = build_specimen(c, progress=update, command="bonesph demo")
        save_specimen(spec_path, spec)
    m = spec.provenance.get("morphometry")
    if m:
        echo(f"measured: BV/TV {100 * m['bv_tv']:.2f} %, Tb.Th {m['tb_th_mm']:.3f} mm, Tb.Sp {m['tb_sp_mm']:.3f} mm")
    t_spec = time.perf_counter() - t0
    summaries = {}
    for tip, c in cases.items():
        folder = out / tip
        status = _status(folder)
        if status is None and folder.exists():  # stopped before its first checkpoint: start it again
            import shutil

            shutil.rmtree(folder)
        if status == "complete":
            echo(f"{folder}: complete, kept")
            summaries[tip] = json.loads((folder / "summary.json").read_text())
            continue
        summaries[tip] = run_case(c, folder, device=device, resume=status is not None, echo=echo,
                                  command="bonesph demo", specimen=spec)
    runs = []
    for tip, c in cases.items():
        folder = out / tip
        log = read_force_log(folder / "force_displacement.csv")
        frames = sorted((folder / "frames").glob("frame_*.npy"))
        delta = np.load(frames[-1])[0] if frames else np.zeros((2, 2))
        box = spec.bone_box_mm
        runs.append({"label": f"{tip} tip", "displacement": log["displacement_mm"], "force": log["force_N"],
                     "delta_xz": delta, "extent": (box[0][0], box[1][0], box[0][2], box[1][2]),
                     "depth": c.loading.depth_mm})
    plot_comparison(out / "comparison.png", runs)
    wall = time.perf_counter() - t0
    demo = {
        "scale": scale, "specimen_seconds": round(t_spec, 1), "wall_seconds": round(wall, 1),
        "runs": {tip: {"particles": s["particles"], "steps": s["steps"], "wall_s": s["wall_s"],
                       "steps_per_s": s["steps_per_s"], "peak_force_n": s["peak_force_n"],
                       "forces_at_mm": s["forces_at_mm"], "compaction": s["compaction"]["final"],
                       "quasi_static": s["quasi_static"]}
                 for tip, s in summaries.items()},
    }
    write_json(out / "demo_summary.json", demo)
    for tip, s in summaries.items():
        f = s["compaction"]["final"] or {}
        pts = ", ".join(f"{p['displacement_mm']:g} mm {p['force_n']:.2f} N" for p in s["forces_at_mm"])
        echo(f"{tip}: peak {s['peak_force_n']:.2f} N; force at {pts or '-'}; compaction ahead "
             f"{f.get('ahead_gain', 0):+.3f}, side {f.get('side_gain', 0):+.3f}, bolus index "
             f"{f.get('bolus_index', 0):+.2f}")
    echo(f"wrote {out}/: flat/, cone/, comparison.png, demo_summary.json ({wall:.0f} s)")
    return demo


def _status(folder: Path) -> str | None:
    rec = folder / "run.json"
    if not rec.exists():
        return None
    try:
        status = json.loads(rec.read_text()).get("status")
    except (OSError, ValueError):
        return None
    if status == "complete" and (folder / "summary.json").exists():
        return "complete"
    return status if (folder / "checkpoint.h5").exists() else None

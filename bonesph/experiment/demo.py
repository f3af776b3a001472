"""``bonesph demo``: the built-in default case.

Until the solver lands, the demo runs the specimen stage end to end on a scaled-down
synthetic block with the morphometry of the reference study's specimen 1 (Kulper et al.
2017, Table 3: BV/TV 17.88 %, Tb.Th 0.22 mm, Tb.Sp 0.54 mm): generate the bone, measure
it, pool it into particles with a resin jacket, and write the specimen, a ParaView file,
the voxel volume, the morphometry and a picture of the block.
"""

from __future__ import annotations

import json
import time
from pathlib import Path
from typing import Callable

import numpy as np

__all__ = ["run_demo", "DEMO_TARGETS", "DEMO_SIZE_MM"]

#: Specimen 1 of Kulper et al. 2017 (Table 3): BV/TV [-], Tb.Th [mm], Tb.Sp [mm].
DEMO_TARGETS = {"bv_tv": 0.1788, "tb_th_mm": 0.22, "tb_sp_mm": 0.54}
#: Half the study's 10 x 10 x 20 mm block along each axis (x, y, z) [mm].
DEMO_SIZE_MM = (5.0, 5.0, 10.0)


def run_demo(out: str | Path, *, echo: Callable[[str], None] = print, seed: int = 0) -> dict:
    """Build and measure the default synthetic specimen; write its files to ``out``.

    Returns:
        The summary written to ``out/summary.json``.
    """
    from bonesph.io.progress import progress_reporter
    from bonesph.io.readers import write_nrrd
    from bonesph.io.specimen_file import save_specimen
    from bonesph.io.specimen_vtk import export_specimen_vtp
    from bonesph.specimen.build import PoolingOptions, specimen_from_volume
    from bonesph.specimen.segmentation import Segmentation
    from bonesph.specimen.synthetic import BoneTargets, generate

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    targets = BoneTargets(**DEMO_TARGETS)
    echo(f"demo: synthetic block {DEMO_SIZE_MM[0]:g} x {DEMO_SIZE_MM[1]:g} x {DEMO_SIZE_MM[2]:g} mm "
         f"with specimen 1's morphometry (BV/TV {targets.bv_tv * 100:.2f} %, Tb.Th {targets.tb_th_mm} mm, "
         f"Tb.Sp {targets.tb_sp_mm} mm)")
    with progress_reporter("generating bone") as update:
        result = generate(targets, size_mm=DEMO_SIZE_MM, seed=seed, progress=update)
    t_gen = time.perf_counter() - t0
    spec = specimen_from_volume(result.volume, Segmentation(lo=1, hi=1, method="binary"),
                                PoolingOptions(group=4, fill_fraction=0.5, resin_mm=0.5),
                                morphometry=result.measured,
                                provenance={"command": "bonesph demo", "seed": seed, "targets": DEMO_TARGETS})
    save_specimen(out / "specimen.h5", spec)
    export_specimen_vtp(out / "specimen.vtp", spec)
    write_nrrd(out / "bone_volume.nrrd", result.volume)
    _plot_specimen(out / "specimen.png", result.volume, spec)
    m = result.measured.as_dict() if result.measured is not None else None
    summary = {"targets": DEMO_TARGETS, "measured": m, "specimen": spec.summary(),
               "generation_seconds": round(t_gen, 2), "wall_seconds": round(time.perf_counter() - t0, 2)}
    summary["specimen"].pop("provenance", None)
    from bonesph.io.atomic import atomic_path

    with atomic_path(out / "summary.json") as tmp:
        tmp.write_text(json.dumps(summary, indent=2))
    if m is not None:
        echo(f"measured: BV/TV {m['bv_tv'] * 100:.2f} %, Tb.Th {m['tb_th_mm']:.3f} mm, "
             f"Tb.Sp {m['tb_sp_mm']:.3f} mm, Tb.N {m['tb_n_per_mm']:.3f} /mm")
    per = spec.counts_per_material()
    echo(f"particles: {spec.particle_count} ({per['bone']} bone, {per['resin']} resin), "
         f"spacing {spec.spacing_mm[0]:.4f} mm")
    echo(f"wrote {out}/: specimen.h5, specimen.vtp, bone_volume.nrrd, specimen.png, summary.json "
         f"({summary['wall_seconds']:.1f} s)")
    return summary


def _plot_specimen(path: Path, volume, spec) -> None:
    """Three orthogonal slices of the bone volume and a coronal slab of the particles."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from bonesph.io.atomic import atomic_path
    from bonesph.specimen.model import BONE

    data = volume.data
    nz, ny, nx = data.shape
    dz, dy, dx = volume.spacing_mm
    fig, axes = plt.subplots(1, 4, figsize=(15, 5), gridspec_kw={"width_ratios": [1, 1, 1, 1.15]})
    axes[0].imshow(data[nz // 2], cmap="gray", extent=(0, nx * dx, ny * dy, 0))
    axes[0].set(title="axial slice (z = Lz/2)", xlabel="x [mm]", ylabel="y [mm]")
    axes[1].imshow(data[:, ny // 2, :], cmap="gray", extent=(0, nx * dx, nz * dz, 0))
    axes[1].set(title="coronal slice (y = Ly/2)", xlabel="x [mm]", ylabel="z [mm] (indentation axis)")
    axes[2].imshow(data[:, :, nx // 2], cmap="gray", extent=(0, ny * dy, nz * dz, 0))
    axes[2].set(title="sagittal slice (x = Lx/2)", xlabel="y [mm]", ylabel="z [mm]")
    pos = spec.positions
    yc = 0.5 * (spec.bone_box_mm[0][1] + spec.bone_box_mm[1][1])
    slab = np.abs(pos[:, 1] - yc) < 0.5 * spec.spacing_mm[1] + 1e-9
    colours = np.where(spec.material_ids[slab] == BONE, 0, 1)
    axes[3].scatter(pos[slab, 0], pos[slab, 2], c=colours, cmap="coolwarm", s=4, marker="s", vmin=0, vmax=1)
    axes[3].set(title="particles, one coronal layer\n(blue bone, red resin)", xlabel="x [mm]", ylabel="z [mm]",
                aspect="equal")
    axes[3].invert_yaxis()
    fig.tight_layout()
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=110)
    plt.close(fig)

"""The study's full scan size (issue 19 item 5): `bonesph specimen from-scan` and `bonesph
morphometry` on a 664 x 664 x 1264 voxel volume (the study's exports), timed with their
peak memory (targets: 15 minutes and 12 GB each on this machine).

The volume is synthetic trabecular bone of specimen 1's morphometry at the study's
0.01733 mm voxels: one generated block (``--block`` voxels along x and y, twice along z)
tiled to the full shape, as 8-bit greyscale (bone 200, marrow 30) in a TIFF stack, so the
commands read a file as they would a scan. ``--scale`` shrinks every edge (0.5: an eighth
of the voxels) to see the scaling first.

    python benchmarks/full_scan.py [--scale 1.0] [--block 166] [--work /tmp/full_scan]

Each command runs as its own process under /usr/bin/time -v (peak resident memory).
Run it on a quiet machine. Measured (benchmarks/results/full_scan.md): the full shape,
from-scan 0.1 min / 0.59 GB, morphometry with the architecture 8.8 min / 5.94 GB.
"""

from __future__ import annotations

import argparse
import re
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

SHAPE = (1264, 664, 664)  # z, y, x
VOXEL_MM = 0.01733


def _volume(path: Path, scale: float, block: int) -> tuple[int, int, int]:
    import tifffile

    from bonesph.experiment.case import SHARED_SPECIMENS_CSV
    from bonesph.specimen.synthetic import BoneTargets, generate, targets_from_specimens_csv

    shape = tuple(max(int(round(s * scale)), 2 * block) for s in SHAPE)
    if path.exists():  # made by an earlier run with the same --scale and --block
        return shape  # type: ignore[return-value]
    t = targets_from_specimens_csv(SHARED_SPECIMENS_CSV, 1)
    res = generate(BoneTargets(bv_tv=t.bv_tv, tb_th_mm=t.tb_th_mm, tb_sp_mm=t.tb_sp_mm),
                   size_mm=(block * VOXEL_MM, block * VOXEL_MM, 2 * block * VOXEL_MM), voxel_size_mm=VOXEL_MM,
                   seed=0)
    tile = np.where(np.asarray(res.volume.data, dtype=bool), 200, 30).astype(np.uint8)
    reps = [int(np.ceil(s / b)) for s, b in zip(shape, tile.shape)]
    with tifffile.TiffWriter(path, bigtiff=True, imagej=False) as w:
        for z in range(shape[0]):
            sl = np.tile(tile[z % tile.shape[0]], (reps[1], reps[2]))[:shape[1], :shape[2]]
            w.write(sl, contiguous=True, resolution=(1.0 / VOXEL_MM, 1.0 / VOXEL_MM),
                    metadata=None)
    return shape  # type: ignore[return-value]


def _timed(cmd: list[str]) -> tuple[float, float, str]:
    t0 = time.perf_counter()
    r = subprocess.run(["/usr/bin/time", "-v", *cmd], capture_output=True, text=True)
    wall = time.perf_counter() - t0
    if r.stdout.strip().startswith("{"):
        print(r.stdout.strip())
    m = re.search(r"Maximum resident set size \(kbytes\): (\d+)", r.stderr)
    rss_gb = int(m.group(1)) / 1024**2 if m else float("nan")
    if r.returncode != 0:
        print(r.stdout[-2000:], r.stderr[-3000:], file=sys.stderr)
    return wall, rss_gb, r.stdout.strip().splitlines()[-4:] if r.stdout else ""


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scale", type=float, default=1.0)
    ap.add_argument("--block", type=int, default=166)
    ap.add_argument("--work", type=Path, default=Path("/tmp/full_scan"))
    ap.add_argument("--only", choices=("from-scan", "morphometry"), default=None,
                    help="run one command")
    a = ap.parse_args()
    a.work.mkdir(parents=True, exist_ok=True)
    vol = a.work / f"scan_{a.scale:g}_{a.block}.tif"
    t0 = time.perf_counter()
    shape = _volume(vol, a.scale, a.block)
    n = int(np.prod(shape))
    print(f"volume {shape[2]} x {shape[1]} x {shape[0]} (x y z) = {n / 1e6:.0f} M voxels, {vol.stat().st_size / 1e9:.2f}"
          f" GB on disk, written in {time.perf_counter() - t0:.0f} s")
    exe = [sys.executable, "-m", "bonesph"]
    rows = []
    for label, cmd in (
        ("specimen from-scan (pool 8, no morphometry)",
         [*exe, "specimen", "from-scan", str(vol), "--window", "75", "255", "--voxel-size", str(VOXEL_MM),
          "--no-morphometry", "--out", str(a.work / "specimen.h5")]),
        ("morphometry (BV/TV, Tb.Th, Tb.Sp, Tb.N, DA, fabric, Conn.D, SMI: the default)",
         [*exe, "morphometry", str(vol), "--window", "75", "255", "--voxel-size", str(VOXEL_MM), "--json"]),
    ):
        if a.only and not label.startswith("specimen " + a.only if a.only == "from-scan" else a.only):
            continue
        wall, rss, tail = _timed(cmd)
        rows.append((label, wall, rss))
        print(f"{label}: {wall / 60:.1f} min, peak {rss:.2f} GB; {tail}")
    print("| command | voxels | wall [min] | peak memory [GB] |\n|---|---|---|---|")
    for label, wall, rss in rows:
        print(f"| {label} | {n / 1e6:.0f} M | {wall / 60:.1f} | {rss:.2f} |")


if __name__ == "__main__":
    main()

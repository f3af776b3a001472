"""Pooling a study-size scan: 664 x 664 x 1264 voxels of 8-bit greyscale (Kulper et al. 2017's
volume of interest at 17.33 um), 8 x 8 x 8 groups, 1 mm resin jacket.

Writes the synthetic scan as an uncompressed NRRD once (about 557 MB), then runs the user
command ``bonesph specimen from-scan`` on it in a child process and reports its wall time
and peak resident memory (getrusage of the child). Targets (issue 2): under 60 s and 4 GB.

    python benchmarks/pooling.py [--workdir DIR] [--keep]
"""

from __future__ import annotations

import argparse
import json
import resource
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

SHAPE_ZYX = (1264, 664, 664)
VOXEL_MM = 0.01733


def write_scan(path: Path) -> None:
    """Greyscale bone-like texture: a periodic 128^3 two-cut Gaussian field tiled over the VOI."""
    from scipy.ndimage import gaussian_filter

    rng = np.random.default_rng(0)
    tile = gaussian_filter(rng.standard_normal((128, 128, 128)).astype(np.float32), 9, mode="wrap")
    tile /= tile.std()
    grey = np.where(np.abs(tile) < 0.35, 200, 40).astype(np.int16) + rng.integers(-20, 20, tile.shape)
    grey = grey.clip(0, 255).astype(np.uint8)
    nz, ny, nx = SHAPE_ZYX
    header = ("NRRD0004\ntype: uint8\ndimension: 3\n"
              f"sizes: {nx} {ny} {nz}\nspace dimension: 3\n"
              f"space directions: ({VOXEL_MM},0,0) (0,{VOXEL_MM},0) (0,0,{VOXEL_MM})\n"
              'space units: "mm" "mm" "mm"\nencoding: raw\nendian: little\n\n')
    reps = (1, -(-ny // 128), -(-nx // 128))
    with open(path, "wb") as f:
        f.write(header.encode("ascii"))
        for k in range(nz):
            f.write(np.tile(grey[k % 128][None], reps)[0, :ny, :nx].tobytes())


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--workdir", type=Path, default=None)
    ap.add_argument("--keep", action="store_true")
    args = ap.parse_args()
    work = args.workdir or Path(tempfile.mkdtemp(prefix="bonesph-pool-"))
    work.mkdir(parents=True, exist_ok=True)
    scan = work / "voi_664x664x1264.nrrd"
    if not scan.exists():
        t = time.perf_counter()
        write_scan(scan)
        print(f"wrote {scan} ({scan.stat().st_size / 1e6:.0f} MB) in {time.perf_counter() - t:.1f} s")
    out = work / "specimen.h5"
    cmd = [sys.executable, "-m", "bonesph", "specimen", "from-scan", str(scan), "--out", str(out),
           "--window", "75", "255", "--pool", "8", "--resin-mm", "1.0", "--no-morphometry"]
    t = time.perf_counter()
    r = subprocess.run(cmd, capture_output=True, text=True)
    wall = time.perf_counter() - t
    peak_mb = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024
    print(r.stdout.strip())
    if r.returncode != 0:
        print(r.stderr, file=sys.stderr)
        sys.exit(r.returncode)
    info = json.loads(subprocess.run([sys.executable, "-m", "bonesph", "specimen", "info", str(out), "--json"],
                                     capture_output=True, text=True, check=True).stdout)
    print(json.dumps({"shape_zyx": SHAPE_ZYX, "voxels": int(np.prod(SHAPE_ZYX)), "wall_s": round(wall, 1),
                      "peak_rss_mb": round(peak_mb), "particles": info["particles_per_material"],
                      "targets": {"wall_s": 60, "peak_rss_mb": 4096}}, indent=2))
    if not args.keep and args.workdir is None:
        shutil.rmtree(work)


if __name__ == "__main__":
    main()

"""Where one solver step's time goes: each compiled loop of the step timed on its own
(minimum of several calls) on the benchmark's bone-like specimen.

    python benchmarks/loop_times.py [--particles 100000] [--reps 7]

Set NUMBA_NUM_THREADS=1 for the single-thread figures (steadier on a noisy machine).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np


def _best_ms(fn, reps: int) -> float:
    ts = []
    for _ in range(reps):
        t0 = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t0)
    return 1e3 * min(ts)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--particles", type=int, default=100_000)
    ap.add_argument("--reps", type=int, default=7)
    args = ap.parse_args()
    import numba

    from bonesph.sph.backends import cpu_loops as _cpu
    from bonesph.sph.kernels import KERNEL_IDS

    sys.path.insert(0, str(Path(__file__).parent))
    from throughput import bench_model

    model, stp = bench_model(args.particles)
    for _ in range(3):
        stp.step()
    st = stp.state
    s = model.settings
    n, h = model.n, model.h
    vl = stp.workspace.verlet
    c = vl.candidates
    nl = vl.update(st.x)
    # the fill writes the pairs in their candidates' slots (fill_candidates_body)
    rows_out = np.empty((n, 2), np.int64)
    j = np.empty(c.j.shape[0], np.int32)
    w = np.empty(c.j.shape[0] if vl.kernel_values else 0)
    fw = np.empty(c.j.shape[0])
    C, active, L = np.empty((n, 3, 3)), np.empty(n), np.empty((n, 3, 3))
    cs = model.wave_speeds(np.float64)
    R, B, A = np.zeros((n, 3, 3)), np.empty((n, 3, 3)), np.empty((n, 5))
    acc, pav, pas = np.empty((n, 3)), np.empty(n), np.empty(n)
    kern = KERNEL_IDS[s.kernel]
    rows = [
        ("fill the pairs (F, and W if needed)",
         lambda: _cpu.fill_from_candidates(st.x, c.rows, c.j, 2 * h, h, np.empty(0), kern, vl.kernel_values, rows_out,
                                           j, w, fw)),
        ("gradient pass (M, its inverse, L)",
         lambda: _cpu.gradient(st.x, st.v, model.mass, st.rho, nl.rows, nl.j, nl.fw, s.kernel_correction,
                               s.correction_det_min, s.correction_min_singular, C, active, L)),
        ("gradient pass without correction",
         lambda: _cpu.gradient(st.x, st.v, model.mass, st.rho, nl.rows, nl.j, nl.fw, False,
                               s.correction_det_min, s.correction_min_singular, C, active, L)),
    ]
    for name, fn in rows:
        print(f"{name:<40} {_best_ms(fn, args.reps):7.1f} ms")
    _cpu.gradient(st.x, st.v, model.mass, st.rho, nl.rows, nl.j, nl.fw, s.kernel_correction, s.correction_det_min,
                  s.correction_min_singular, C, active, L)
    print(f"{'  (particles with the full inverse)':<40} {100 * active.mean():7.1f} %")
    force = _best_ms(lambda: _cpu.forces(st.x, st.v, model.mass, st.rho, cs, h, st.sig, R, nl.rows, nl.j, nl.w,
                                         nl.fw, C, s.kernel_correction, s.av_alpha, s.av_beta, 0, model.w_dp, acc,
                                         pav, pas, B, A, nl.band), args.reps)
    print(f"{'force pass (half pairs)':<40} {force:7.1f} ms")
    print(f"{'whole step':<40} {_best_ms(lambda: stp.step(), args.reps):7.1f} ms")
    print(f"{n} particles, {nl.pair_count / n:.1f} pairs and {c.pair_count / n:.1f} candidates per particle, "
          f"{numba.get_num_threads()} threads")


if __name__ == "__main__":
    main()

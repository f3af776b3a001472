"""What a meshed implant costs per step: the 6.5 mm cancellous screw (its SDF on a grid of
half the particle spacing) against the analytic 6.5 mm flat rod, on the same synthetic
block at the study's 0.1386 mm spacing (issue 18: mesh contact adds at most 20 % to a
step). Both indenters start at the open face and are driven in; after a warm-up the
steps are timed, and the contact stage alone (the compiled loop over every particle,
each rejected by its bounding cylinder or evaluated in the SDF).

    python benchmarks/mesh_contact.py [--steps 200] [--size 10 10 8]

Run it on a quiet machine (nothing else on the cores).
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path


def main() -> None:
    from bonesph.experiment.assemble import build_experiment, build_specimen
    from bonesph.experiment.case import parse_case
    from bonesph.implants.parametric import screw_mesh
    from bonesph.sph.step import make_stepper

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=100)
    ap.add_argument("--size", type=float, nargs=3, default=[10.0, 10.0, 8.0])
    ap.add_argument("--depths", type=float, nargs="+", default=[0.0, 2.0, 5.0])
    a = ap.parse_args()
    tmp = Path(tempfile.mkdtemp())
    t0 = time.perf_counter()
    mesh = screw_mesh()
    mesh.export(tmp / "screw.stl")
    print(f"screw mesh: {len(mesh.faces):,} triangles ({time.perf_counter() - t0:.1f} s)")
    base = {"specimen": {"specimen_row": 4, "size_mm": a.size, "jacket": "wall", "resin_mm": 0.0, "pool": 4},
            "indenter": {"tip": "flat", "diameter_mm": 6.5}, "loading": {"depth_mm": 3.0}}
    case = parse_case(base, source="benchmark")
    spec = build_specimen(case)
    rows = []
    for label, ind in (("analytic flat rod 6.5 mm", {}), ("meshed 6.5 mm screw", {"mesh": str(tmp / "screw.stl")})):
        c = parse_case({**base, "indenter": {**base["indenter"], **ind}}, source="benchmark")
        t1 = time.perf_counter()
        exp = build_experiment(c, spec)
        t_build = time.perf_counter() - t1
        stp = make_stepper(exp.model)
        for _ in range(20):
            stp.step()
        be, st = stp.backend, stp.state
        t1 = time.perf_counter()
        for _ in range(a.steps):
            stp.step()
        per_step = (time.perf_counter() - t1) / a.steps
        # the contact stage alone with the implant at each depth (its offset set, the
        # particles where they are: the cost is which particles the SDF is evaluated for,
        # not the forces), the best of 5 rounds of 10 calls
        by_depth = {}
        offset0 = st.indenter_offset_mm
        for depth in a.depths:
            st.indenter_offset_mm = exp.start_gap_mm + depth
            best, n_in = float("inf"), 0
            for _ in range(5):
                c0 = time.perf_counter()
                for _ in range(10):
                    n_in = be.contact(st, st.dt, 1e-3)[1]
                best = min(best, (time.perf_counter() - c0) / 10)
            by_depth[depth] = (best, n_in)
        st.indenter_offset_mm = offset0
        rows.append((label, exp.model.n, per_step, by_depth, t_build))
        print(f"{label}: {exp.model.n:,} particles, {1e3 * per_step:.1f} ms/step near the face, model built in "
              f"{t_build:.1f} s; contact stage " + ", ".join(f"{1e3 * t:.2f} ms at {d:g} mm ({n:,} particles "
                                                            f"inside)" for d, (t, n) in by_depth.items()))
    (_, _, s0, c0, _), (_, _, s1, c1, _) = rows
    print("depth [mm] | step (analytic) [ms] | contact analytic [ms] | contact mesh [ms] | mesh adds to a step")
    for d in a.depths:
        extra = c1[d][0] - c0[d][0]
        print(f"{d:g} | {1e3 * s0:.1f} | {1e3 * c0[d][0]:.2f} | {1e3 * c1[d][0]:.2f} | {100 * extra / s0:+.1f} %")


if __name__ == "__main__":
    main()

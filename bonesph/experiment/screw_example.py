"""``bonesph run --example screw`` and ``--example screw-quick``: a 6.5 mm cancellous bone
screw (AO-like: major 6.5, minor 3.0, pitch 2.75 mm, buttress thread) driven into a
synthetic twin of the study's specimen 4 with pitch-coupled rotation (one pitch per
turn), then pulled straight out (an axial pull-out test), in one run.

- ``screw``: the study's block (10 x 10 x 20 mm, its particle spacing), 10 mm deep.
- ``screw-quick``: the same screw into an 8 x 8 x 7 mm block of the same bone at
  0.277 mm particles (groups of 8 voxels), 4 mm deep, at twice the quasi-static speed
  fraction: a few minutes on a laptop, for trying it; its numbers are not converged.

Both turn on the Gray-Monaghan-Swift artificial stress (eps 0.3): a thread wedges the
bone apart, and without it the particles tear behind the thread (the tensile instability;
tests/verification/test_screw_insertion.py).

The run folder gets the screw's mesh (``implant.stl``) and the case (``case.toml``, which
reads the mesh from beside it), so it can be run again with ``bonesph run``.
"""

from __future__ import annotations

from pathlib import Path

from bonesph.errors import InputError

__all__ = ["SCREW_EXAMPLES", "screw_example_case", "write_screw_example"]

SCREW = {"major_diameter_mm": 6.5, "minor_diameter_mm": 3.0, "pitch_mm": 2.75, "thread": "buttress"}

SCREW_EXAMPLES = {
    "screw": {"size_mm": [10.0, 10.0, 20.0], "pool": None, "depth_mm": 10.0, "screw_length_mm": 16.0,
              "speed_fraction": 0.01},
    "screw-quick": {"size_mm": [8.0, 8.0, 7.0], "pool": 8, "depth_mm": 4.0, "screw_length_mm": 8.0,
                    "speed_fraction": 0.02},
}


def screw_example_case(which: str) -> dict:
    """The case dictionary of an example (its mesh path ``implant.stl``, relative)."""
    if which not in SCREW_EXAMPLES:
        raise InputError(f"--example {which!r} is unknown", f"choose one of {', '.join(SCREW_EXAMPLES)}")
    e = SCREW_EXAMPLES[which]
    spec = {"source": "synthetic", "specimen_row": 4, "size_mm": e["size_mm"], "jacket": "wall", "seed": 0}
    if e["pool"] is not None:
        spec["pool"] = e["pool"]
    return {
        "name": f"example-{which}",
        "specimen": spec,
        "indenter": {"mesh": "implant.stl", "tip": "cone", "diameter_mm": SCREW["major_diameter_mm"],
                     "friction": 0.15},
        "loading": {"speed_fraction": e["speed_fraction"],
                    "phases": [{"kind": "insert", "depth_mm": e["depth_mm"], "pitch_mm": SCREW["pitch_mm"]},
                               {"kind": "hold"},
                               {"kind": "pull", "depth_mm": 0.0}]},
        # the thread wedges the bone apart: without the artificial stress SPH tears behind it
        # (tests/verification/test_screw_insertion.py: voids of 2x the screw's volume)
        "solver": {"artificial_stress_eps": 0.3},
        "output": {"sample_mm": 0.05, "density_mm": 4.0, "snapshot_mm": 8.0, "frame_mm": 1.0,
                   "checkpoint_mm": 4.0},
    }


def write_screw_example(which: str, folder: Path) -> Path:
    """Write the example's screw mesh and case into ``folder``; returns the case file."""
    from bonesph.experiment.case import parse_case, resolved_toml
    from bonesph.implants.parametric import screw_mesh
    from bonesph.io.atomic import atomic_path

    data = screw_example_case(which)
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    mesh = screw_mesh(major_diameter_mm=SCREW["major_diameter_mm"], minor_diameter_mm=SCREW["minor_diameter_mm"],
                      pitch_mm=SCREW["pitch_mm"], length_mm=SCREW_EXAMPLES[which]["screw_length_mm"],
                      thread=SCREW["thread"])
    with atomic_path(folder / "implant.stl") as tmp:
        mesh.export(tmp, file_type="stl")
    case = parse_case(data, source=f"--example {which}", base_dir=folder)
    path = folder / "example_case.toml"
    text = resolved_toml(case, header=f"bonesph --example {which}: {__doc__.splitlines()[0]}")
    text = text.replace(str((folder / "implant.stl").resolve()), "implant.stl")
    with atomic_path(path) as tmp:
        Path(tmp).write_text(text, encoding="utf-8")
    return path

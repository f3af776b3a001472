"""A small indentation run against its stored force-displacement curve.

The stored curve (tests/regression/data/stored_curve_flat.csv) was made by
tests/regression/data/make_stored_curve.py at commit eb42b19, after issue 16 changed the
time step on purpose (Courant number 0.4 instead of 0.3, the contact spring's limit at
leapfrog's share): 712 steps and peak 0.42760 N, against 973 steps and 0.42805 N
(-0.11 %) at 567f4b2, where it had shown the execution-layer refactor bitwise neutral.
This test runs the same case through today's code (run_case: synthetic bone, particles,
the stepper, the force log) and asks for the same forces.
"""

from __future__ import annotations

import importlib.util
from pathlib import Path

import numpy as np
import pytest

DATA = Path(__file__).resolve().parent / "data"

#: |F - F_stored| <= FORCE_TOL_OF_PEAK * max|F_stored| at every sample. On the machine that
#: made the file the run is deterministic and the refactor is bitwise neutral (the curves
#: agree in every digit the log keeps, 10 significant digits). Another CPU, compiler or
#: thread count changes the last bit of some float64 operations (FMA contraction, vector
#: widths, the order of a parallel sum: relative 1e-16 per operation). The run answers a
#: perturbation in proportion, not chaotically: a relative change of the bone modulus of
#: 1e-7 moves these forces by 9.6e-8 of the peak, one of 1e-4 by 9.6e-5 (measured), so
#: round-off seeds stay orders of magnitude below 1e-9 after the 712 steps (the
#: kill-and-resume test in test_run.py holds the same kind of run to 1e-9). 1e-6 of the
#: peak leaves a factor 1000 over that and still catches a change of the modulus by 1e-5,
#: far below any physical or numerical change a refactor could make by mistake.
FORCE_TOL_OF_PEAK = 1e-6


def _generator():
    spec = importlib.util.spec_from_file_location("make_stored_curve", DATA / "make_stored_curve.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_flat_run_reproduces_the_stored_curve(tmp_path):
    gen = _generator()
    facts, stored = gen.read_stored()
    assert facts["commit"] == "eb42b19"
    summary, curve = gen.run_curve(tmp_path / "run")
    # the same particles and the same steps first: a different specimen (the generator or
    # the pooling changed) would make the force comparison meaningless
    assert summary["particles"] == int(facts["particles"])
    assert summary["steps"] == int(facts["steps"])
    np.testing.assert_array_equal(curve["step"], stored["step"])
    # the prescribed travel: kinematics only, equal to the log's 10 digits
    np.testing.assert_allclose(curve["displacement_mm"], stored["displacement_mm"], rtol=1e-9, atol=1e-12)
    peak = float(np.abs(stored["force_N"]).max())
    assert peak > 0.1  # the run loads the bone (0.43 N): the comparison is not of zeros
    np.testing.assert_allclose(curve["force_N"], stored["force_N"], rtol=0, atol=FORCE_TOL_OF_PEAK * peak)
    assert summary["peak_force_n"] == pytest.approx(float(facts["peak_force_n"]), rel=FORCE_TOL_OF_PEAK)

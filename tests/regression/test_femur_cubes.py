"""Three real femoral cubes through `bonesph stiffness`'s pipeline, against their
published micro-FE stiffness (../shared/data/femur_cubes; Deng et al. 2024, from
Hazrati-Marangalou 2013).

The band asserted is the one benchmarks/femur_cubes.py measured (docs/stiffness.md):
the ratio bonesph KUBC / published of the normal terms, with the command's default
(second-order correction). The three cubes here are among the
lightest (so the test is fast); a change to the solver's operator, the pooling or the
boundary conditions that moves them out of the band fails this test.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[2]
DATA = ROOT.parent / "shared" / "data" / "femur_cubes"
pytestmark = pytest.mark.skipif(not DATA.is_dir(), reason="needs ../shared/data/femur_cubes beside the checkout")

# the 5-95 % range of the ratios of C11, C22, C33 over all 127 cubes with the command's
# default, the second-order correction (benchmarks/results/femur_cubes.md, setting
# 'second_order': 0.755-1.018), widened to 0.75-1.20 so that the three cubes here sit inside
# it as measured (their 9 ratios: 0.795-1.172; light cubes, whose struts bend, gain most
# from second order)
RATIO_LO, RATIO_HI = 0.75, 1.20
CUBES = ["1098_4", "1386_3", "1098_1"]  # three of the lightest (fast); volFrac 0.139, 0.157, 0.169


# all three with -m slow (42 s a cube: the default suite's time); the default run checks the
# apparent stiffness on phantoms with exact answers (test_homogenization, test_cli)
@pytest.mark.slow
@pytest.mark.parametrize("name", CUBES)
def test_cube_ratio_in_band(name):
    sys.path.insert(0, str(ROOT / "benchmarks"))
    import femur_cubes as fc

    pub = fc.published()
    r = fc.cube_task(name, 63, "second_order", 2, "kubc", "partial", rtol=1e-3)
    ratio = np.diag(np.array(r["C"]))[:3] / np.diag(pub[name]["C"])[:3]
    assert np.all((RATIO_LO <= ratio) & (ratio <= RATIO_HI)), ratio
    assert r["bv_voxels"] == pytest.approx(pub[name]["vf"], rel=0.05)  # the threshold study: f >= 63

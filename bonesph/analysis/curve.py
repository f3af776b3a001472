"""The study's processed force-displacement curve (SPEC section 4).

The displacement is re-zeroed where the force first reaches a threshold (5 N in the
study: it removes the slack before the indenter bears on the bone); the force is then
reported at every 1 mm of the re-zeroed displacement, with the peak force.
"""

from __future__ import annotations

import numpy as np

__all__ = ["processed_curve"]


def processed_curve(displacement_mm, force_n, *, zero_force_n: float = 5.0, step_mm: float = 1.0) -> dict:
    """Re-zero, sample every ``step_mm`` and find the peak.

    Args:
        displacement_mm: indenter displacement, increasing [mm].
        force_n: indentation force at those displacements [N].
        zero_force_n: threshold of the re-zeroing [N] (study: 5).
        step_mm: reporting interval of the re-zeroed displacement [mm] (study: 1).

    Returns:
        dict with ``zero_force_n``; ``zero_at_displacement_mm`` (linear interpolation
        at the first upward crossing, None when the force never reaches the threshold);
        ``forces_at_mm``: [{"displacement_mm", "force_n"}] at step_mm, 2 step_mm, ...
        up to the last re-zeroed displacement (linear interpolation between samples);
        ``peak_force_n`` and ``peak_at_displacement_mm`` (re-zeroed; None when not
        zeroed, then the raw displacement is in ``peak_at_raw_displacement_mm``).
    """
    d = np.asarray(displacement_mm, dtype=np.float64)
    f = np.asarray(force_n, dtype=np.float64)
    if d.shape != f.shape or d.ndim != 1:
        raise ValueError("displacement and force must be 1-D arrays of the same length")
    out = {"zero_force_n": float(zero_force_n), "zero_at_displacement_mm": None, "forces_at_mm": [],
           "peak_force_n": None, "peak_at_displacement_mm": None, "peak_at_raw_displacement_mm": None}
    if d.size == 0:
        return out
    k_peak = int(np.argmax(f))
    out["peak_force_n"] = float(f[k_peak])
    out["peak_at_raw_displacement_mm"] = float(d[k_peak])
    above = np.flatnonzero(f >= zero_force_n)
    if above.size == 0:
        return out
    k = int(above[0])
    if k == 0:
        d0 = float(d[0])
    else:  # linear interpolation between the samples around the crossing
        f0, f1 = f[k - 1], f[k]
        d0 = float(d[k - 1] + (zero_force_n - f0) / (f1 - f0) * (d[k] - d[k - 1]))
    out["zero_at_displacement_mm"] = d0
    dz = d - d0
    # the peak of the re-zeroed curve (after the crossing)
    kp = k + int(np.argmax(f[k:]))
    out["peak_force_n"] = float(f[kp])
    out["peak_at_displacement_mm"] = float(dz[kp])
    out["peak_at_raw_displacement_mm"] = float(d[kp])
    n_steps = int(np.floor(dz[-1] / step_mm + 1e-9))
    for j in range(1, n_steps + 1):
        out["forces_at_mm"].append({"displacement_mm": j * step_mm,
                                    "force_n": float(np.interp(j * step_mm, dz, f))})
    return out

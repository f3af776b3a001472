"""Compute backends: where the step's stages run and where the arrays live.

:func:`bonesph.sph.step.advance` is the solver step, written once; it calls a backend for
every stage. A backend supplies only launchers (of the single-source bodies in
:mod:`bonesph.sph.particle_loops` and :mod:`bonesph.sph.second_order_loops`, compiled by
:func:`bonesph.sph.retarget.compiled`) and memory:

==========================  ==============================================================
method                      what it does (the stage of ``advance``)
==========================  ==============================================================
``max_sq_speed()``          max_i |v_i|^2 (the stable step)
``kick(st, dt)``            v += dt a with the constraints; the five energy sums
``prescribed_force()``      the holding forces of the prescribed particles (n, 3), host
``drift(st, dt)``           x += dt v (XSPH where the device has it)
``neighbours(st)``          the pairs of the current positions
``correction(st, pairs)``   the kernel correction alone (the rest state's forces)
``gradient(st, pairs)``     correction and velocity gradient L
``split(st, dt)``           D, W from L, density by continuity; the stress power before
``update_materials(st, dt)``  each material's stress update on its own particles (a
                            nonlocal softening reads this step's pairs)
``stress_power(st)``        the stress power after, and the plastic dissipation
``forces(st, pairs)``       a = div(sigma) + viscosity + artificial stress; their powers
``contact(st, dt)``         the indenter's contact forces: total, count, friction power
``finish(st, contact)``     a += f_contact / m, a -= c v
``catch_ejecta(lo, hi)``    stop particles outside a box: (count, kinetic energy)
``upload(st)``, ``download(st)``  move the state's arrays to / from the device
==========================  ==============================================================

:mod:`.cpu` runs on the host's cores (Numba ``prange``) on the state's own arrays;
:mod:`.cuda` keeps the arrays on an NVIDIA GPU (Numba CUDA); the stepper picks one
(:func:`bonesph.sph.step.make_backend`). Nothing here imports Numba.
"""

from __future__ import annotations

import os as _os

__all__ = ["SERIAL_BELOW", "DEVICES", "cuda_available", "member_mask"]

#: Below this many particles the CPU loops run on one thread: the start-up and join of
#: each parallel loop (tens of microseconds, up to a millisecond on a busy machine) costs
#: more than it saves on small verification models.
#: ``BONESPH_SERIAL_BELOW`` overrides it (0: always parallel; a huge number: always serial,
#: which also skips compiling the parallel copies; docs/architecture.md says why the test
#: suite keeps the default).
SERIAL_BELOW = int(_os.environ.get("BONESPH_SERIAL_BELOW", "4000"))

#: The devices a stepper can run on.
DEVICES = ("cpu", "cuda")


def cuda_available() -> bool:
    """True when Numba sees a CUDA device (or the CUDA simulator is enabled)."""
    try:
        from numba import cuda

        return bool(cuda.is_available())
    except Exception:  # noqa: BLE001 - no CUDA toolkit, driver or numba-cuda
        return False


def member_mask(n: int, idx):
    """uint8 (n,): 1 on the particles idx (a material's, for its nonlocal average)."""
    import numpy as np

    mask = np.zeros(n, np.uint8)
    mask[idx] = 1
    return mask

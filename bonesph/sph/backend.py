"""Single-source compilation: the same physics functions for the CPU and the GPU.

The physics is written once as small plain-Python functions (kernels, pair terms, stress
updates). :func:`compile_family` compiles a group of them for one target: each function
is re-created with its global names pointing at the *compiled* versions of the others, then
compiled with ``numba.njit`` (CPU) or ``numba.cuda.jit(device=True)`` (GPU). Only the thin
launch loops (``prange`` loops on the CPU, thread-indexed kernels on the GPU) differ.

Nothing here imports Numba until a family is compiled, so ``import bonesph`` stays quick.
"""

from __future__ import annotations

import types
from typing import Callable, Iterable

__all__ = ["compile_family", "cuda_available", "SERIAL_BELOW"]

#: Below this many particles the CPU loops run on one thread: the start-up and join of
#: each parallel loop (tens of microseconds, up to a millisecond on a busy machine) costs
#: more than it saves on small verification models.
SERIAL_BELOW = 4000

_CACHE: dict = {}


def compile_family(functions: Iterable[Callable], target: str = "cpu") -> types.SimpleNamespace:
    """Compile functions that call one another, for one target.

    Args:
        functions: plain Python functions, callees before callers; an item may be a
            (name, function) pair to compile a function under another name (the name its
            callers use).
        target: 'cpu' (numba.njit, inlined, cached on disk) or 'cuda' (device functions).

    Returns:
        A namespace with one compiled function per name.
    """
    items = tuple(f if isinstance(f, tuple) else (f.__name__, f) for f in functions)
    key = (target, tuple((name, f.__module__, f.__qualname__) for name, f in items))
    if key in _CACHE:
        return _CACHE[key]
    if target == "cpu":
        import numba

        jit = numba.njit(inline="always", cache=False)
    elif target == "cuda":
        from numba import cuda

        jit = cuda.jit(device=True)
    else:
        raise ValueError(f"unknown target {target!r}: 'cpu' or 'cuda'")
    compiled: dict[str, Callable] = {}
    for name, fn in items:
        g = dict(fn.__globals__)
        g.update(compiled)
        clone = types.FunctionType(fn.__code__, g, name, fn.__defaults__, fn.__closure__)
        clone.__qualname__ = fn.__qualname__
        clone.__module__ = fn.__module__
        compiled[name] = jit(clone)
    ns = types.SimpleNamespace(**compiled)
    _CACHE[key] = ns
    return ns


def cuda_available() -> bool:
    """True when Numba sees a CUDA device (or the CUDA simulator is enabled)."""
    try:
        from numba import cuda

        return bool(cuda.is_available())
    except Exception:  # noqa: BLE001 - no CUDA toolkit, driver or numba-cuda
        return False

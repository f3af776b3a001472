"""One source, two devices: the physics functions compiled for the CPU and for CUDA.

The physics is written once as small plain-Python functions (kernels, pair terms, the
contact law, the per-particle bodies of the solver's loops). Each is marked with
:func:`device_function` where it is defined, which records it in a registry in
definition order (callees are defined, or imported, before their callers).
:func:`compiled` turns the whole registry into a module of compiled functions for one
target: each function is re-created by :func:`retarget` with its global names pointing
at the *compiled* versions of the functions it calls, then compiled with
``numba.njit(inline='always')`` (CPU) or ``numba.cuda.jit(device=True)`` (CUDA). The
backends' launch loops call them as ``dev.name(...)`` (``dev = compiled(target)``).

A function that calls a plain Python function which is not registered would reach
Numba's typing as an untyped global, far from its cause; :func:`compiled` checks every
registered body first and names the caller and the callee instead
(:func:`unregistered_calls`, also run by the test suite).

:func:`retarget` is the one place the package re-creates a function with other globals
(the per-material loops bind their material's point function, the CPU loops make a
serial copy under another name for the disk cache); :func:`bind` is its use for a
function outside the registry that calls registered ones (each material's point
function, compiled per material). Nothing here imports Numba until a
target is compiled, so ``import bonesph`` stays quick.
"""

from __future__ import annotations

import importlib
import types
from typing import Callable

__all__ = ["device_function", "registry", "retarget", "compiled", "bind", "unregistered_calls", "DEVICE_MODULES"]

#: The modules that define device functions, imported (in this order) before a target is
#: compiled, so the registry is complete whatever the caller imported first.
DEVICE_MODULES = ("bonesph.sph.kernels", "bonesph.sph.pair_physics", "bonesph.sph.revolved_sdf",
                  "bonesph.sph.grid_sdf",
                  "bonesph.sph.contact", "bonesph.sph.particle_loops", "bonesph.sph.second_order_loops",
                  "bonesph.sph.materials.elastic", "bonesph.sph.materials.softened_von_mises",
                  "bonesph.sph.materials.crushable_bone")

_REGISTRY: dict[str, Callable] = {}
_COMPILED: dict[str, types.ModuleType] = {}


def device_function(fn: Callable | None = None, *, name: str | None = None):
    """Register ``fn`` as a device function (returned unchanged: it stays plain Python,
    callable as the NumPy-level reference).

    Args:
        fn: the function (decorator without arguments).
        name: the name its callers use, when it differs from ``fn.__name__``.
    """
    def register(f: Callable) -> Callable:
        key = name or f.__name__
        old = _REGISTRY.get(key)
        if old is not None and (old.__module__, old.__qualname__) != (f.__module__, f.__qualname__):
            raise ValueError(f"device function {key!r} is registered twice ({old.__module__}.{old.__qualname__} "
                             f"and {f.__module__}.{f.__qualname__}); give one of them another name")
        _REGISTRY[key] = f
        _COMPILED.clear()  # a new function: compiled namespaces are incomplete
        return f

    return register(fn) if fn is not None else register


def _load() -> None:
    for mod in DEVICE_MODULES:
        importlib.import_module(mod)


def registry() -> dict[str, Callable]:
    """The registered device functions by name, in registration order (all device
    modules loaded)."""
    _load()
    return dict(_REGISTRY)


def retarget(fn: Callable, name: str | None = None, qualname: str | None = None, **bindings) -> Callable:
    """A copy of plain function ``fn`` whose global names in ``bindings`` are replaced.

    Args:
        fn: a plain Python function.
        name, qualname: the copy's names (Numba's disk cache tells compiled functions of
            one file apart by qualified name).
        **bindings: global name -> the object the copy sees under that name.
    """
    g = dict(fn.__globals__)
    g.update(bindings)
    clone = types.FunctionType(fn.__code__, g, name or fn.__name__, fn.__defaults__, fn.__closure__)
    clone.__qualname__ = qualname or fn.__qualname__
    clone.__module__ = fn.__module__
    clone.__doc__ = fn.__doc__
    return clone


def _called_globals(fn: Callable) -> list[str]:
    """Global names of ``fn``'s code that refer to plain Python functions."""
    out = []
    for nm in fn.__code__.co_names:
        obj = fn.__globals__.get(nm)
        if isinstance(obj, types.FunctionType):
            out.append(nm)
    return out


def unregistered_calls() -> list[tuple[str, str]]:
    """(caller, callee) for every registered function that calls a plain Python function
    not in the registry, or one registered after it (it would be compiled without it)."""
    reg = registry()
    order = {k: n for n, k in enumerate(reg)}
    bad = []
    for name, fn in reg.items():
        for callee in _called_globals(fn):
            if callee not in order or order[callee] >= order[name]:
                bad.append((name, callee))
    return bad


def compiled(target: str = "cpu") -> types.ModuleType:
    """The registry compiled for ``target`` ('cpu' or 'cuda'), as a module whose
    attributes are the compiled functions (made once per process and target).

    Raises:
        ValueError: an unknown target, or a device function calling an unregistered one.
    """
    if target in _COMPILED:
        return _COMPILED[target]
    if target == "cpu":
        import numba

        jit = numba.njit(inline="always", cache=False)
    elif target == "cuda":
        from numba import cuda

        jit = cuda.jit(device=True)
    else:
        raise ValueError(f"unknown target {target!r}: 'cpu' or 'cuda'")
    bad = unregistered_calls()
    if bad:
        caller, callee = bad[0]
        raise ValueError(f"device function {caller!r} calls {callee!r}, which is not a device function registered "
                         f"before it; decorate {callee!r} with @device_function (bonesph.sph.retarget)")
    dev = types.ModuleType(f"bonesph.sph.compiled_{target}", f"The device functions compiled for {target}.")
    for name, fn in _REGISTRY.items():
        setattr(dev, name, jit(retarget(fn, name=name, **{k: getattr(dev, k) for k in _called_globals(fn)})))
    _COMPILED[target] = dev
    return dev


def bind(fn: Callable, target: str) -> Callable:
    """A copy of ``fn`` (not itself registered, e.g. a material's point function, which
    every material module names alike) whose calls to registered device functions go to
    their versions compiled for ``target``; compile the copy as the caller needs."""
    dev = compiled(target)
    return retarget(fn, **{k: getattr(dev, k) for k in _called_globals(fn) if k in _REGISTRY})

"""The execution layer's structure: the device-function registry is complete, the
package has no import cycles, and a stepper's state may be edited between steps.

These assert properties of the code itself (what a new maintainer relies on), so they
are exact: no tolerance.
"""

from __future__ import annotations

import ast
from pathlib import Path

import numpy as np
import pytest

PACKAGE = Path(__file__).resolve().parents[2] / "bonesph"


def _module_name(path: Path) -> str:
    rel = path.relative_to(PACKAGE.parent).with_suffix("")
    parts = list(rel.parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def import_graph() -> dict[str, set[str]]:
    """bonesph module -> the bonesph modules it imports (at the top or in a function)."""
    modules = {_module_name(p): p for p in PACKAGE.rglob("*.py")}
    graph: dict[str, set[str]] = {m: set() for m in modules}
    for mod, path in modules.items():
        package = mod if path.name == "__init__.py" else mod.rpartition(".")[0]
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            targets = []
            if isinstance(node, ast.Import):
                targets = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom):
                base = node.module or ""
                if node.level:
                    base = ".".join(package.split(".")[: len(package.split(".")) - node.level + 1] + ([base] if base
                                                                                                     else []))
                # "from pkg import sub" is an import of the submodule (the package's
                # __init__ runs before any of its submodules, which is not a cycle)
                targets = [f"{base}.{a.name}" if f"{base}.{a.name}" in modules else base for a in node.names]
            for t in targets:
                if t in modules and t != mod:
                    graph[mod].add(t)
    return graph


def _cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """Strongly connected components with more than one module (Tarjan)."""
    index, low, stack, on, out = {}, {}, [], set(), []
    counter = [0]

    def visit(v):
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on.add(v)
        for w in graph[v]:
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                out.append(sorted(comp))

    for v in graph:
        if v not in index:
            visit(v)
    return out


def test_no_import_cycles():
    """No module imports (directly or through others) a module that imports it back,
    counting imports inside functions too. A package's __init__ re-exporting its
    submodules is the one allowed pattern (the submodule does not import it back)."""
    cycles = _cycles(import_graph())
    assert not cycles, f"import cycles: {cycles}"


def test_every_name_a_device_function_calls_is_registered():
    """A registered body that calls an unregistered plain function (or one registered
    after it) would fail in Numba's typing far from its cause; the registry names it."""
    from bonesph.sph.retarget import registry, unregistered_calls

    reg = registry()
    assert "contact_body" in reg and "kernel_pair" in reg and "forces2_body" in reg
    assert unregistered_calls() == []


def _helper(a):
    return a


def _caller(a):
    return _helper(a)


def test_an_unregistered_callee_is_named(monkeypatch):
    from bonesph.sph import retarget

    monkeypatch.setattr(retarget, "_REGISTRY", dict(retarget.registry()))
    monkeypatch.setattr(retarget, "_COMPILED", {})
    retarget.device_function(_caller)
    assert ("_caller", "_helper") in retarget.unregistered_calls()
    with pytest.raises(ValueError, match="'_caller' calls '_helper'"):
        retarget.compiled("cpu")


def test_cpu_state_edits_between_steps_take_effect():
    """The CPU stepper advances the state's own arrays: a velocity set between steps is
    the one the next kick starts from (v^(n+1/2) = v + dt a, and a = 0 in a stress-free
    block at rest, so v stays exactly what was set for a block with no viscosity)."""
    from bonesph.sph.materials import elastic
    from bonesph.sph.step import make_stepper
    from bonesph.verification.setups import case_settings, lattice, single_material_model

    par = elastic.ElasticParams(youngs_modulus_mpa=300, poisson_ratio=0.3, density_t_per_mm3=1.9e-9)
    model = single_material_model(lattice(4, 4, 4, 0.1), 0.1, elastic, par, settings=case_settings(av_alpha=0.0))
    stepper = make_stepper(model)
    stepper.state.v[:] = [10.0, 0.0, 0.0]  # rigid translation: no strain rate, no force
    x0 = stepper.state.x.copy()
    stepper.step()
    st = stepper.state
    assert np.array_equal(st.v, np.broadcast_to([10.0, 0.0, 0.0], st.v.shape))
    assert np.allclose(st.x - x0, [10.0 * st.dt, 0.0, 0.0], rtol=0, atol=1e-15)


def test_a_state_of_another_model_is_refused():
    from bonesph.sph.materials import elastic
    from bonesph.sph.solver import SolverError
    from bonesph.sph.step import Stepper, initial_state
    from bonesph.verification.setups import case_settings, lattice, single_material_model

    par = elastic.ElasticParams(youngs_modulus_mpa=300, poisson_ratio=0.3, density_t_per_mm3=1.9e-9)
    small = single_material_model(lattice(3, 3, 3, 0.1), 0.1, elastic, par, settings=case_settings())
    big = single_material_model(lattice(4, 4, 4, 0.1), 0.1, elastic, par, settings=case_settings())
    with pytest.raises(SolverError, match="the state has 27 particles, the model 64"):
        Stepper(big, initial_state(small))

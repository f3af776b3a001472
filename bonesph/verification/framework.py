"""Registry, runner and table of the verification cases."""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass
from typing import Callable

__all__ = ["CaseResult", "CASES", "register", "run_cases", "format_table"]


@dataclass(frozen=True)
class CaseResult:
    """One checked number.

    Attributes:
        name: case and quantity, e.g. 'p_wave_speed'.
        measured: what the solver gave.
        reference: the analytic / independent value.
        rel_error: (measured - reference) / |reference| (or the absolute error where the
            reference is 0, e.g. a conservation residual; said in ``note``).
        tolerance: the largest |rel_error| that passes.
        passed: |rel_error| <= tolerance.
        note: units, reference equation, resolution.
        seconds: wall time of the case that produced it.
    """

    name: str
    measured: float
    reference: float
    rel_error: float
    tolerance: float
    passed: bool
    note: str = ""
    seconds: float = 0.0

    def as_dict(self) -> dict:
        """JSON-ready (the ``bonesph verify --json`` schema)."""
        return asdict(self)


def check(name: str, measured: float, reference: float, tolerance: float, note: str = "",
          absolute: bool = False) -> CaseResult:
    """A CaseResult from a measurement, a reference and a tolerance."""
    measured = float(measured)
    reference = float(reference)
    err = measured - reference if absolute or reference == 0 else (measured - reference) / abs(reference)
    return CaseResult(name=name, measured=measured, reference=reference, rel_error=float(err),
                      tolerance=float(tolerance), passed=bool(abs(err) <= tolerance), note=note)


CASES: dict[str, Callable[[bool], list[CaseResult]]] = {}


def register(name: str):
    """Decorator: add a case ``fn(quick: bool) -> list[CaseResult]`` to the registry."""

    def deco(fn):
        CASES[name] = fn
        return fn

    return deco


def run_cases(names: list[str] | None = None, *, quick: bool = True, progress=None) -> list[CaseResult]:
    """Run the named cases (all by default), in registry order."""
    from bonesph.verification import cases  # noqa: F401  (registers the cases)

    out: list[CaseResult] = []
    for name, fn in CASES.items():
        if names and name not in names:
            continue
        if progress is not None:
            progress(name)
        t0 = time.perf_counter()
        results = fn(quick)
        dt = time.perf_counter() - t0
        out.extend(CaseResult(**{**r.as_dict(), "seconds": round(dt, 2)}) for r in results)
    return out


def format_table(results: list[CaseResult]) -> str:
    """Plain-text table: case, measured, reference, relative error, tolerance, pass."""
    rows = [("case", "measured", "reference", "rel_error", "tolerance", "pass", "s")]
    for r in results:
        rows.append((r.name, f"{r.measured:.6g}", f"{r.reference:.6g}", f"{r.rel_error:+.3e}",
                     f"{r.tolerance:.3g}", "PASS" if r.passed else "FAIL", f"{r.seconds:.1f}"))
    widths = [max(len(row[k]) for row in rows) for k in range(len(rows[0]))]
    lines = ["  ".join(c.ljust(w) for c, w in zip(row, widths)) for row in rows]
    lines.insert(1, "  ".join("-" * w for w in widths))
    return "\n".join(lines)

"""Verification of the solver against analytic solutions, conservation laws and an
independent finite-element solution: ``bonesph verify`` and ``tests/verification``."""

from bonesph.verification.framework import CaseResult, run_cases

__all__ = ["CaseResult", "run_cases"]

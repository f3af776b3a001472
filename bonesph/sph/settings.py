"""Numerical settings of the SPH solver: every stabilisation parameter explicit, with its
default and the reason for it."""

from __future__ import annotations

from dataclasses import asdict, dataclass

from bonesph.errors import InputError

__all__ = ["SolverSettings"]


@dataclass(frozen=True, kw_only=True)
class SolverSettings:
    """Discretisation and stabilisation of the SPH solid solver.

    Attributes:
        kernel: 'cubic' (M4 B-spline, default) or 'wendland_c2'.
        h_factor: smoothing length h = h_factor x particle spacing (support 2h). 1.2
            reaches the second lattice shell, enough for struts a few particles thick.
        kernel_correction: Randles-Libersky / Bonet-Lok gradient correction (default on).
            Makes the gradient of linear fields exact wherever the neighbourhood is not
            degenerate (free surfaces included); where the correction matrix is singular
            (|det| <= correction_det_min: struts one particle thick) its pseudo-inverse
            corrects the directions the neighbours span. Measured (benchmarks/
            thin_struts.py, uniaxial compression, E_app/E for struts 1/2/3/4/6 particles
            wide): uncorrected 0.13/0.37/0.52/0.60/0.68, corrected
            1.28/1.02/1.04/1.03/1.04 (1.38 for one particle before the s_min
            regularisation); a P-wave in a 6 x 6 particle column travels 15 % slow
            uncorrected, 0.8 % corrected. Trabeculae are 1-3 particles thick, hence the default.
        correction_det_min: the singularity threshold of the correction matrix (which
            is the identity in a full neighbourhood).
        correction_min_singular: s_min, the smallest singular value of the moment matrix
            M_i that is inverted exactly; smaller ones are regularised to
            sigma / s_min^2 (pair_physics.correction_inverse; its row-sum-norm test
            bounds ||C_i||_2 by sqrt(3) / s_min). Without it, nearly
            singular neighbourhoods (struts of pooled bone: ||C|| up to ~300 measured on a
            synthetic specimen, 15 % of the bone particles with a singular value below
            0.1) amplify the gradient and the particle's effective stiffness until the
            CFL step is unstable. 0 = exact inverses wherever det > correction_det_min.
        correction_order: 1 (default: linear fields exact) or 2 (quadratic fields exact:
            a weighted least-squares fit of gradient and Hessian over the neighbours,
            particle_loops.gradient2_body, with the momentum equation its transpose).
            Bending is a quadratic displacement field: in the outer layers of a beam five
            particles thick first order reads the bending strain at 0.87 of exact
            (benchmarks/bending_consistency.py), which makes the oscillating plate's
            period 17 % long; second order: 6 % at five particles, 3 % at eight. But its
            boundary layer is softer under uniform load (a dense cube under kinematic
            conditions 0.84 D against 0.96; prisms in tension 0.86 against 0.97), so it
            is an option for bending-dominated problems (docs/architecture.md). Costs
            about three times the gradient and force passes.
        correction_min_pivot: a second-order neighbourhood whose Jacobi-scaled 9 x 9
            moment matrix has a Cholesky pivot below this (a basis function it cannot
            tell from the others: struts one or two particles thick, edges) uses the
            first-order correction instead (pair_physics.moment_rows9).
        av_alpha: Monaghan viscosity, linear term. 1.0 damps the high-frequency
            particle noise that an explicit, undamped solid otherwise keeps ringing with;
            it acts only between approaching particles, and its dissipation is booked in
            the energy balance. Use 0 for wave-propagation checks.
        av_beta: Monaghan viscosity, quadratic term (shocks only); 0 for quasi-static.
        av_reconstruct: the viscosity damps only the part of each pair's approach that the
            velocity field's linear part does not explain (pair_physics.reconstructed_approach):
            particle noise and jumps keep it, a smooth compression does not pay it. Off by
            default (Monaghan's, on the whole approach). Issue 17: with Monaghan's at
            alpha 1 the viscosity took 10-37 % of the external work of the indentation runs,
            more at coarser spacing, and a uniform crushable block's flat-punch force fell
            16-28 % at 2-5 mm with alpha 0.2 (validation/foam_tips.py); on the twins the
            reconstruction lowered the viscous share only from 36 to 34 % (validation/README.md).
        artificial_stress_eps: Gray-Monaghan-Swift epsilon (0.3 in their paper); 0 turns
            it off (default). It counters the tensile instability of the uncorrected
            scheme; with the corrected kernel it injected energy into the oscillating
            plate (x8 within 0.75 period at 0.3) while the plate without it stayed
            stable and conserved energy, so it is off unless asked for.
        artificial_stress_n: the exponent n of f_ij = (W(r)/W(dp))^n (GMS: 4).
        xsph_eps: XSPH velocity smoothing of the position update (Monaghan 1989); 0 =
            off (default: it alters the kinematics of a solid).
        cfl: time step dt = cfl h / (c + |v|max) (Courant number), 0.4 by default.
            Measured (benchmarks/stable_step.py): unstable at 1.0 on an elastic lattice,
            between 0.6 and 0.7 on the bone-like benchmark specimen; and 0.4 against 0.3
            moved the forces of the coarse study model by at most 2 % (cone) and 5 %
            (flat), less than halving the indenter speed does (21 % flat),
            benchmarks/results/quasi_static_rate.md. It was 0.3 up to issue 16.
        mass_scaling: density multiplier for the inertia (quasi-static runs; forces of a
            quasi-static run do not depend on it while kinetic energy stays small). It
            lengthens the stable step by sqrt(mass_scaling).
        damping_per_s: mass-proportional velocity damping c [1/s] (a = ... - c v), for
            dynamic relaxation to a quasi-static state; 0 = off. Its dissipation is
            booked in the energy balance.
        dtype: 'float64' (CPU default) or 'float32' (state arrays).
    """

    kernel: str = "cubic"
    h_factor: float = 1.2
    kernel_correction: bool = True
    correction_det_min: float = 1e-3
    correction_min_singular: float = 0.2
    correction_order: int = 1
    correction_min_pivot: float = 1e-3
    av_alpha: float = 1.0
    av_beta: float = 0.0
    av_reconstruct: bool = False
    artificial_stress_eps: float = 0.0
    artificial_stress_n: int = 4
    xsph_eps: float = 0.0
    cfl: float = 0.4
    mass_scaling: float = 1.0
    damping_per_s: float = 0.0
    dtype: str = "float64"

    def __post_init__(self) -> None:
        if self.kernel not in ("cubic", "wendland_c2"):
            raise InputError(f"kernel {self.kernel!r} is unknown", "choose 'cubic' or 'wendland_c2'")
        checks = [
            ("h_factor", 0.8 <= self.h_factor <= 3.0, "a value in [0.8, 3] (1.2 is usual)"),
            ("correction_det_min", self.correction_det_min >= 0, "a value >= 0"),
            ("correction_min_singular", 0 <= self.correction_min_singular < 1, "a value in [0, 1)"),
            ("correction_order", self.correction_order in (1, 2), "1 or 2"),
            ("correction_min_pivot", 0 < self.correction_min_pivot < 1, "a value in (0, 1), such as 1e-3"),
            ("av_alpha", self.av_alpha >= 0, "a value >= 0"),
            ("av_beta", self.av_beta >= 0, "a value >= 0"),
            ("artificial_stress_eps", self.artificial_stress_eps >= 0, "a value >= 0 (0.3 in GMS 2001)"),
            ("artificial_stress_n", int(self.artificial_stress_n) == self.artificial_stress_n and self.artificial_stress_n > 0,
             "a positive integer (4 in GMS 2001)"),
            ("xsph_eps", 0 <= self.xsph_eps <= 1, "a value in [0, 1]"),
            ("cfl", 0 < self.cfl <= 1, "a Courant number in (0, 1]"),
            ("mass_scaling", self.mass_scaling >= 1, "a factor >= 1"),
            ("damping_per_s", self.damping_per_s >= 0, "a value >= 0"),
        ]
        for name, ok, fix in checks:
            if not ok:
                raise InputError(f"solver setting {name} = {getattr(self, name)!r} is out of range", f"give {fix}")
        if self.dtype not in ("float64", "float32"):
            raise InputError(f"dtype {self.dtype!r} is unknown", "choose 'float64' or 'float32'")

    @property
    def second_order(self) -> bool:
        """The second-order kernel correction is on."""
        return bool(self.kernel_correction) and int(self.correction_order) == 2

    def as_dict(self) -> dict:
        """Plain dictionary (for provenance and case files)."""
        return asdict(self)

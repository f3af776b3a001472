"""The indenter's motion: a list of segments, each a constant velocity (after a ramp) that
runs until its end condition is met, and the one function that moves the indenter by a
step (:func:`move_indenter`, called by :func:`bonesph.sph.step.advance` on every device).

A segment prescribes, in the indenter's frame:

- an axial speed along the implant's axis [mm/s] (positive: in),
- a lateral velocity perpendicular to it [mm/s] (a cut-out push),
- an angular speed about the axis [rad/s] (right-handed about the axis direction),

all multiplied by the same half-sine ramp from 0 over ``ramp_s`` after the segment
starts, and it ends when

- ``"offset"``: the axial displacement reaches ``target`` [mm] (the last step is
  shortened so that it lands on it exactly; the rotation of a pitch-coupled insertion
  is shortened with it, so the coupling holds to round-off),
- ``"angle"``: the rotation reaches ``target`` [rad] (likewise),
- ``"lateral"``: the lateral displacement along the segment's direction reaches
  ``target`` [mm] (likewise),
- ``"time"``: ``target`` seconds have passed since it started (a hold),
- ``"force_up"`` / ``"force_down"``: the axial force rises to / falls to ``target``
  [N] (force-limited reversal: the cycles of a force-controlled test between two
  forces); the axial displacement may not pass ``limit`` [mm] on the way (the run
  stops with an error naming the force that was not reached),
- ``"never"``.

After the last segment the indenter rests. Legacy loading (a speed, a ramp, a stop) is
the one segment :meth:`Segment.legacy`, with the old rule (the speed drops to 0 once the
displacement before the step has reached the stop), stateless as before (the ramp runs
from t = 0, the segment index is not used), so its runs are unchanged bit for bit.

The state carries the segment's index and start time (checkpointed), so a resumed run
continues the same segment. ``indenter_path_mm`` grows by dt max(|surface speed|,
v_ref): the fastest point of the indenter's surface (translation plus rim speed), and
at least the loading's reference speed (so that holds move it too); the run schedules
its outputs on it when the loading has phases (the displacement is not monotone then).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from bonesph.errors import SolverError

__all__ = ["Segment", "END_KINDS", "move_indenter", "schedule_done"]

END_KINDS = ("offset", "angle", "lateral", "time", "force_up", "force_down", "never")


@dataclass(frozen=True)
class Segment:
    """One constant-velocity piece of the indenter's motion (module docstring).

    Attributes:
        axial_mm_s: speed along the axis [mm/s] (+ in, - out).
        lateral_mm_s: velocity perpendicular to the axis [mm/s] (3,), world frame.
        omega_rad_s: angular speed about the axis [rad/s].
        ramp_s: the half-sine ramp from 0 after the segment starts [s].
        end: one of END_KINDS.
        target: the end value (mm, rad, s or N as ``end`` says).
        limit: for force ends, the axial displacement not to pass [mm].
        exact: land on the target (False: the legacy stop rule).
        phase: index of the case's phase this segment belongs to.
        label: what it is ("insert", "pull-out", "cycle 2 load", ...).
    """

    axial_mm_s: float = 0.0
    lateral_mm_s: tuple[float, float, float] = (0.0, 0.0, 0.0)
    omega_rad_s: float = 0.0
    ramp_s: float = 0.0
    end: str = "never"
    target: float = 0.0
    limit: float | None = None
    exact: bool = True
    phase: int = 0
    label: str = ""

    def __post_init__(self) -> None:
        if self.end not in END_KINDS:
            raise ValueError(f"segment end {self.end!r} is not one of {END_KINDS}")

    @classmethod
    def legacy(cls, speed_mm_s: float, omega_rad_s: float, ramp_s: float, stop_mm: float | None) -> "Segment":
        """The one segment of a loading given as a speed, a ramp and a stop."""
        return cls(axial_mm_s=speed_mm_s, omega_rad_s=omega_rad_s, ramp_s=ramp_s,
                   end="never" if stop_mm is None else "offset", target=0.0 if stop_mm is None else stop_mm,
                   exact=False, label="push")

    def ramp(self, t_in: float) -> float:
        """The ramp's factor at ``t_in`` seconds into the segment."""
        if self.ramp_s > 0 and t_in < self.ramp_s:
            return 0.5 * (1 - math.cos(math.pi * t_in / self.ramp_s))
        return 1.0

    def lateral_direction(self) -> np.ndarray:
        """The unit lateral direction (zero when there is no lateral motion)."""
        v = np.asarray(self.lateral_mm_s, dtype=np.float64)
        n = float(np.sqrt(v @ v))
        return v / n if n > 0 else v


def schedule_done(segments, st) -> bool:
    """Whether the state has run through every segment."""
    return st.indenter_segment >= len(segments)


def _reached(seg: Segment, st, axis: np.ndarray) -> bool:
    """Whether a segment's end condition holds at the state (before the step)."""
    if seg.end == "force_up":
        return st.indenter_force_n >= seg.target
    if seg.end == "force_down":
        return st.indenter_force_n <= seg.target
    return False


def move_indenter(segments, st, dt: float, *, axis, v_ref: float, rim_mm: float) -> None:
    """Move the indenter of state ``st`` by one step ``dt`` [s] through ``segments``:
    sets its axial speed, angular speed and world velocity over the step, and advances
    its displacement, angle, lateral displacement, path, and segment.

    Args:
        segments: the loading's segments (:class:`Segment`).
        st: the state (indenter_* fields).
        dt: the step [s].
        axis: the indenter's unit axis (3,).
        v_ref: the loading's reference speed [mm/s] (the path's least rate).
        rim_mm: the indenter's largest radius (its rim speed is omega rim).

    Raises:
        SolverError: a force-limited segment passed its displacement limit.
    """
    axis = np.asarray(axis, dtype=np.float64)
    t_mid = st.t + 0.5 * dt
    if len(segments) == 1 and not segments[0].exact:
        # the legacy loading is stateless (a function of t and the displacement): a state
        # may be handed from one such loading to another
        seg = segments[0]
        f = seg.ramp(t_mid)
        if seg.end == "offset" and st.indenter_offset_mm >= seg.target:
            f = 0.0
        axial, omega = seg.axial_mm_s * f, seg.omega_rad_s * f
        st.indenter_speed, st.indenter_omega_rad_s = float(axial), float(omega)
        st.indenter_velocity_mm_s = axial * axis
        st.indenter_offset_mm += dt * axial
        st.indenter_angle_rad += dt * omega
        _advance_path(st, dt, abs(axial) + abs(omega) * rim_mm, v_ref)
        return
    # segments whose condition already holds (a force reached) end before the step
    while st.indenter_segment < len(segments) and _reached(segments[st.indenter_segment], st, axis):
        _next(st, segments)
    if st.indenter_segment >= len(segments):
        _set_rest(st)
        _advance_path(st, dt, 0.0, v_ref)
        return
    seg = segments[st.indenter_segment]
    f = seg.ramp(t_mid - st.indenter_segment_t0)
    axial, omega = seg.axial_mm_s * f, seg.omega_rad_s * f
    lateral = np.asarray(seg.lateral_mm_s, dtype=np.float64) * f
    finished = False
    if seg.exact:
        rate, remaining = 0.0, 0.0
        if seg.end == "offset":
            remaining = seg.target - st.indenter_offset_mm
            if remaining * axial < 0.0:  # the target lies the other way (after force-limited cycles)
                axial, omega = -axial, -omega
            rate = axial
        elif seg.end == "angle":
            rate, remaining = omega, seg.target - st.indenter_angle_rad
        elif seg.end == "lateral":
            u = seg.lateral_direction()
            rate, remaining = float(lateral @ u), seg.target - float(st.indenter_lateral_mm @ u)
        elif seg.end == "time":
            finished = (st.t + dt) - st.indenter_segment_t0 >= seg.target
        if seg.end in ("offset", "angle", "lateral"):
            if abs(remaining) <= 1e-12 or remaining * rate < 0.0:
                scale, finished = 0.0, True  # there already (or past it, turning the wrong way)
            elif abs(rate) * dt >= abs(remaining):
                scale, finished = remaining / (rate * dt), True
            else:
                scale = 1.0
            axial, omega, lateral = axial * scale, omega * scale, lateral * scale
    if seg.limit is not None and seg.end in ("force_up", "force_down"):
        past = st.indenter_offset_mm + dt * axial
        if (seg.axial_mm_s > 0 and past > seg.limit) or (seg.axial_mm_s < 0 and past < seg.limit):
            word = "rise to" if seg.end == "force_up" else "fall to"
            raise SolverError(f"{seg.label}: the force did not {word} {seg.target:g} N before the implant's "
                              f"displacement reached {seg.limit:.3f} mm (force now {st.indenter_force_n:.2f} N)")
    st.indenter_speed = float(axial)
    st.indenter_omega_rad_s = float(omega)
    st.indenter_velocity_mm_s = axial * axis + lateral
    st.indenter_offset_mm += dt * axial
    st.indenter_angle_rad += dt * omega
    if lateral.any():
        st.indenter_lateral_mm = st.indenter_lateral_mm + dt * lateral
    surface = math.sqrt(axial * axial + float(lateral @ lateral)) + abs(omega) * rim_mm
    _advance_path(st, dt, surface, v_ref)
    if finished:
        _next(st, segments, t_end=st.t + dt)


def _next(st, segments, t_end: float | None = None) -> None:
    st.indenter_segment += 1
    st.indenter_segment_t0 = st.t if t_end is None else t_end


def _set_rest(st) -> None:
    st.indenter_speed = 0.0
    st.indenter_omega_rad_s = 0.0
    st.indenter_velocity_mm_s = np.zeros(3)


def _advance_path(st, dt: float, surface_speed: float, v_ref: float) -> None:
    st.indenter_path_mm += dt * max(surface_speed, v_ref)

"""A case's ``[[loading.phases]]`` made into the solver's motion segments
(:class:`bonesph.sph.motion.Segment`), checked against the specimen before the run.

Depths are the implant tip's depth below the bone's open face, along the implant's axis
[mm] (0: the tip at the face; the run starts with the tip ``start_gap`` above it). The
kinds (case.PhaseSection lists the keys of each):

- ``push``: along the axis to a deeper ``depth_mm``; ``pull``: back to a shallower one
  (default 0, out of the bone): pull-out.
- ``insert``: translation and rotation coupled at one ``pitch_mm`` per turn (a screw
  driven in, or backed out when the depth is shallower); right- or left-handed. Its
  default speeds put the thread's rim at the loading's quasi-static speed:
  v_axial = v / sqrt(1 + (2 pi r / p)^2), omega = 2 pi v_axial / p.
- ``turn``: rotation by ``angle_deg`` about the axis alone (default rim speed: v).
- ``hold``: the implant still for ``duration_s`` (default: five P-wave transits of the
  block, time for the bone to settle).
- ``lateral``: a push perpendicular to the axis by ``distance_mm`` towards the azimuth
  ``direction_deg`` (cut-out).
- ``cycles``: ``count`` cycles of load and unload, between two depths
  (``depth_min_mm``, ``depth_max_mm``) or two forces (``force_min_n``, ``force_max_n``:
  the implant reverses where the axial force reaches them, the turning points of a
  force-controlled test run at a constant displacement rate).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from bonesph.errors import InputError
from bonesph.sph.motion import Segment

__all__ = ["MotionPlan", "plan_motion", "lateral_direction"]

#: a hold's default length in P-wave transits of the block height
HOLD_TRANSITS = 5.0


@dataclass(frozen=True)
class MotionPlan:
    """The segments of a case's phases and what the run needs to schedule on them.

    Attributes:
        segments: the motion.
        path_mm: the indenter path they add up to (force-limited cycles counted at their
            displacement limits: an upper bound), for the progress bar.
        kinds: the case phase's kind of each segment.
    """

    segments: tuple[Segment, ...]
    path_mm: float
    kinds: tuple[str, ...]


def lateral_direction(axis: np.ndarray, direction_deg: float) -> np.ndarray:
    """The unit vector perpendicular to ``axis`` nearest the azimuth ``direction_deg``
    in the x-y plane (x: 0 deg, y: 90 deg)."""
    a = math.radians(direction_deg)
    u = np.array([math.cos(a), math.sin(a), 0.0])
    axis = np.asarray(axis, dtype=np.float64)
    u = u - (u @ axis) * axis
    n = float(np.linalg.norm(u))
    if n < 1e-9:
        raise InputError(f"the lateral direction {direction_deg:g} deg lies along the implant's axis",
                         "tilt the implant less or push in another direction")
    return u / n


def plan_motion(phases, *, gap_mm: float, v_ref: float, ramp_s: float, rim_mm: float, axis,
                hold_s: float, max_depth_mm: float) -> MotionPlan:
    """The segments of ``phases`` (case.PhaseSection items), checked in order.

    Args:
        phases: the case's phases.
        gap_mm: the tip's start distance above the open face, along the axis [mm].
        v_ref: the quasi-static speed [mm/s] (every speed's default).
        ramp_s: each segment's ramp [s].
        rim_mm: the implant's largest radius [mm].
        axis: its unit axis (3,).
        hold_s: a hold's default duration [s].
        max_depth_mm: the deepest the tip may go (the room above the fixed bottom) [mm].

    Raises:
        InputError: a phase that cannot follow the ones before it (naming it and the fix).
    """
    axis = np.asarray(axis, dtype=np.float64)
    segs: list[Segment] = []
    kinds: list[str] = []
    depth: float | None = -gap_mm  # None after force-limited cycles: not known before the run
    angle = 0.0
    lateral = np.zeros(3)
    path = 0.0

    def where(i: int, p) -> str:
        return f"loading.phases[{i}] ({p.kind})"

    def to(i: int, p, target: float, deeper: bool | None) -> None:
        if target > max_depth_mm + 1e-9:
            raise InputError(f"{where(i, p)}: depth {target:g} mm is past the {max_depth_mm:.2f} mm of bone above "
                             "the fixed bottom", f"give a depth of at most {max_depth_mm:.2f} mm")
        if depth is not None and deeper is not None:
            if deeper and not target > depth + 1e-9:
                raise InputError(f"{where(i, p)}: depth {target:g} mm is not deeper than the {depth:g} mm the "
                                 "phases before it reach", "push to a deeper depth, or use pull to go back")
            if not deeper and not target < depth - 1e-9:
                raise InputError(f"{where(i, p)}: depth {target:g} mm is not shallower than the {depth:g} mm "
                                 "the phases before it reach", "pull to a shallower depth, or use push")

    for i, p in enumerate(phases):
        v = p.speed_mm_s or v_ref
        if p.kind in ("push", "pull"):
            target = p.depth_mm if p.depth_mm is not None else 0.0
            to(i, p, target, p.kind == "push")
            sign = 1.0 if p.kind == "push" else -1.0
            label = "push-in" if p.kind == "push" else "pull-out"
            segs.append(Segment(axial_mm_s=sign * v, ramp_s=ramp_s, end="offset", target=target + gap_mm,
                                phase=i, label=label))
            path += abs(target - depth) if depth is not None else max_depth_mm
            depth = target
        elif p.kind == "insert":
            to(i, p, p.depth_mm, None)
            if depth is not None and abs(p.depth_mm - depth) < 1e-9:
                raise InputError(f"{where(i, p)}: depth {p.depth_mm:g} mm is where the implant already is",
                                 "give the depth to drive the implant to")
            inward = depth is None or p.depth_mm > depth
            va = p.speed_mm_s or v_ref / math.sqrt(1.0 + (2.0 * math.pi * rim_mm / p.pitch_mm) ** 2)
            hand = -1.0 if p.hand == "left" else 1.0
            sign = 1.0 if inward else -1.0
            omega = sign * hand * 2.0 * math.pi * va / p.pitch_mm
            segs.append(Segment(axial_mm_s=sign * va, omega_rad_s=omega, ramp_s=ramp_s, end="offset",
                                target=p.depth_mm + gap_mm, phase=i, label="insert" if inward else "back-out"))
            travel = abs(p.depth_mm - depth) if depth is not None else max_depth_mm
            # the rotation over the travel: omega x (travel / va); None when the travel is not
            # known before the run (after force-limited cycles)
            angle = angle + omega * travel / va if depth is not None and angle is not None else None
            path += travel * math.sqrt(1.0 + (2.0 * math.pi * rim_mm / p.pitch_mm) ** 2)
            depth = p.depth_mm
        elif p.kind == "turn":
            omega = math.radians(p.angular_speed_deg_s) if p.angular_speed_deg_s else v / max(rim_mm, 1e-9)
            a = math.radians(p.angle_deg)
            if angle is None:  # its target is absolute: the angle before it must be known
                raise InputError(f"{where(i, p)}: the implant's angle before this turn is not known before the "
                                 "run (an insertion after force-limited cycles)",
                                 "put the turn before the cycles, or cycle between depths")
            angle += a
            segs.append(Segment(omega_rad_s=math.copysign(omega, a), ramp_s=ramp_s, end="angle", target=angle,
                                phase=i, label="turn"))
            path += abs(a) * rim_mm
        elif p.kind == "hold":
            t = p.duration_s if p.duration_s is not None else hold_s
            segs.append(Segment(end="time", target=t, phase=i, label="hold"))
            path += t * v_ref
        elif p.kind == "lateral":
            u = lateral_direction(axis, p.direction_deg or 0.0)
            target = float(lateral @ u) + p.distance_mm
            lateral = lateral + p.distance_mm * u
            segs.append(Segment(lateral_mm_s=tuple((v * u).tolist()), ramp_s=ramp_s, end="lateral", target=target,
                                phase=i, label="lateral push"))
            path += p.distance_mm
        elif p.kind == "cycles":
            for c in range(1, p.count + 1):
                if p.depth_max_mm is not None:
                    if c == 1:
                        to(i, p, p.depth_max_mm, None)
                    segs.append(Segment(axial_mm_s=v, ramp_s=ramp_s, end="offset", target=p.depth_max_mm + gap_mm,
                                        phase=i, label=f"cycle {c} load"))
                    segs.append(Segment(axial_mm_s=-v, ramp_s=ramp_s, end="offset", target=p.depth_min_mm + gap_mm,
                                        phase=i, label=f"cycle {c} unload"))
                    path += abs(p.depth_max_mm - (depth if depth is not None else p.depth_min_mm)) \
                        + (p.depth_max_mm - p.depth_min_mm)
                    depth = p.depth_min_mm
                else:
                    segs.append(Segment(axial_mm_s=v, ramp_s=ramp_s, end="force_up", target=p.force_max_n,
                                        limit=max_depth_mm + gap_mm, phase=i, label=f"cycle {c} load"))
                    segs.append(Segment(axial_mm_s=-v, ramp_s=ramp_s, end="force_down", target=p.force_min_n,
                                        limit=0.0, phase=i, label=f"cycle {c} unload"))
                    path += 2.0 * (max_depth_mm + gap_mm)
                    depth = None
        else:  # the case's Literal keeps this out
            raise InputError(f"{where(i, p)}: unknown kind", "see `bonesph run --example screw`")
        kinds.extend([p.kind] * (len(segs) - len(kinds)))
    # each moving segment's ramp: the path grows at v_ref while the speed is below it
    # (a half-sine ramp over ramp_s covers half the distance of full speed)
    path += sum(0.5 * v_ref * ramp_s for g in segs if g.end != "time")
    return MotionPlan(segments=tuple(segs), path_mm=path, kinds=tuple(kinds))


# ---------------------------------------------------------------------- after the run
def phase_summary(log: dict, segments: list[dict]) -> dict:
    """What a run in phases measured, from its force log (columns segment, force_N,
    torque_Nmm, displacement_mm) and its segments (run.json's derived "phases").

    Returns:
        peak_insertion_torque_nmm: the largest |torque| while inserting or turning;
        peak_pullout_force_n: the largest pull (minus the axial force) while pulling out
        or backing out; peak_push_in_force_n: the largest axial force while pushing in
        or inserting; cycles: per cycle the depth and force at the end of loading and of
        unloading (residual_depth_mm: the depth where unloading ended); segments: per
        segment its label, rows, the depth and force at its end, the force and torque
        extremes. None where the run had no such phase.
    """
    seg = np.asarray(log.get("segment", np.zeros(0)), dtype=np.int64)
    f = np.asarray(log["force_N"], float)
    tq = np.asarray(log.get("torque_Nmm", np.zeros_like(f)), float)
    d = np.asarray(log["displacement_mm"], float)
    per, cycles = [], {}
    peaks = {"insert": [], "pull": [], "push": []}
    for s in segments:
        k = s["segment"]
        rows = np.flatnonzero(seg == k)
        entry = {"segment": k, "phase": s["phase"], "kind": s["kind"], "label": s["label"], "rows": int(rows.size)}
        if rows.size:
            last = rows[-1]
            entry.update(end_depth_mm=float(d[last]), end_force_n=float(f[last]),
                         max_force_n=float(f[rows].max()), min_force_n=float(f[rows].min()),
                         max_abs_torque_nmm=float(np.abs(tq[rows]).max()))
            if s["kind"] in ("insert", "turn") and s["label"] != "back-out":
                peaks["insert"].append(entry["max_abs_torque_nmm"])
            if s["kind"] == "pull" or s["label"] == "back-out":
                peaks["pull"].append(-entry["min_force_n"])
            if s["kind"] == "push" or s["label"] == "insert":
                peaks["push"].append(entry["max_force_n"])
            if s["kind"] == "cycles":
                c, what = s["label"].split()[1], s["label"].split()[2]
                cyc = cycles.setdefault(int(c), {"cycle": int(c)})
                cyc[f"{what}_end_depth_mm"] = entry["end_depth_mm"]
                cyc[f"{what}_end_force_n"] = entry["end_force_n"]
                if what == "unload":
                    cyc["residual_depth_mm"] = entry["end_depth_mm"]
        per.append(entry)
    top = {k: (max(v) if v else None) for k, v in peaks.items()}
    return {"peak_insertion_torque_nmm": top["insert"], "peak_pullout_force_n": top["pull"],
            "peak_push_in_force_n": top["push"], "cycles": [cycles[c] for c in sorted(cycles)], "segments": per}

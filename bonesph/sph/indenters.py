"""Rigid indenters as signed distance functions (SDFs).

An indenter is a rigid body described by its signed distance ``phi`` [mm]: negative
inside the solid, zero on its surface, positive outside, with the outward unit normal
``n = grad(phi)``. The contact law (:mod:`bonesph.sph.contact`) only needs ``phi`` and
``n`` at particle positions, so any body that can answer those two questions fits the
solver: the study's flat and conical tips, a screw, a blade, a meshed implant.

Frame (docs/conventions.md): z points into the specimen, the bone occupies z > 0 and the
indenter starts outside it (tip at z <= 0) and moves along its ``axis`` (default +z). The
body lies behind its tip: the tip is the body's leading point, the one deepest into the
specimen, so ``tip_z`` is the body's *largest* z (its lowest point when the specimen is
drawn below the indenter), and the body extends from there towards -z. The flat face of
the flat tip therefore has outward normal +z, facing the bone. The solver moves the body
by calling ``sdf(points, offset_mm)`` with the current displacement along the axis;
:meth:`Indenter.translate` gives a moved copy for the same purpose (indenters are
immutable).

Bodies of revolution (:meth:`Indenter.revolved`, and from it :meth:`Indenter.flat` and
:meth:`Indenter.cone`) are exact: a point at axial coordinate ``h`` and radial distance
``rho`` from the axis is nearest to the surface within its own meridian half-plane
(every other meridian is farther away), so the 3-D distance is the 2-D distance from
``(rho, h)`` to the closed (r, h) profile polygon, leaving out the polygon's edges that
lie on the axis (they are inside the solid, not on its surface). The sign comes from an
inside test of the 2-D polygon. Corners and rims are handled by the point-to-segment
distance, which is exact at edge ends too.

Compiled kernels: the same SDF for one point from a packed float64 array
(:meth:`RevolvedIndenter.pack`) is :func:`bonesph.sph.revolved_sdf.revolved_sdf_point`, a
registered device function (compiled for the CPU and CUDA from one source); the packed
layout is documented there.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from bonesph.errors import InputError
from bonesph.sph.revolved_sdf import PACK_HEADER

__all__ = [
    "Indenter",
    "RevolvedIndenter",
    "FunctionIndenter",
    "MeshIndenter",
    "mesh_indenter",
    "tilted_axis",
    "rotation_from_z",
    "PACK_HEADER",
    "cone_length_mm",
]

_Z_AXIS = (0.0, 0.0, 1.0)
# Below this distance (relative to the profile's size) the direction from the nearest
# surface point is round-off; the nearest edge's outward normal is used instead.
_NORMAL_EPS = 1e-12  # same constant inlined in revolved_sdf.revolved_sdf_point


def cone_length_mm(diameter_mm: float, vertex_angle_deg: float) -> float:
    """Axial length of a cone of base ``diameter_mm`` and full vertex angle [mm].

    ``(diameter / 2) / tan(vertex_angle / 2)``; 4.80 mm for the study's 5 mm, 55 deg tip.
    """
    return 0.5 * diameter_mm / math.tan(math.radians(0.5 * vertex_angle_deg))


def _unit_axis(axis: Sequence[float]) -> np.ndarray:
    a = np.asarray(axis, dtype=np.float64).reshape(-1)
    if a.shape != (3,) or not np.all(np.isfinite(a)) or np.linalg.norm(a) == 0.0:
        raise InputError(
            f"indenter axis {tuple(np.ravel(axis))} is not a non-zero 3-vector",
            "give the direction of motion as three numbers, e.g. (0, 0, 1) for +z",
        )
    return a / np.linalg.norm(a)


def _radial_fallback(a: np.ndarray) -> np.ndarray:
    """A unit vector perpendicular to ``a``, used as the radial direction on the axis.

    x-hat projected off ``a`` (y-hat when ``a`` is close to x): (1, 0, 0) for the +z axis.
    Same rule as the compiled kernel.
    """
    ex = np.array([1.0, 0.0, 0.0]) if abs(a[0]) <= 0.9 else np.array([0.0, 1.0, 0.0])
    u = ex - (ex @ a) * a
    return u / np.linalg.norm(u)


def _circle_box(
    origin: np.ndarray, axis: np.ndarray, r: np.ndarray, h: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Axis-aligned box of the circles (radius r_k at axial h_k): bounds the revolved body.

    Every point of the revolved polygon is a convex combination of points on its vertex
    circles (same azimuth), so the box of those circles bounds the body.
    """
    centres = origin[None, :] + h[:, None] * axis[None, :]
    spread = np.sqrt(np.clip(1.0 - axis**2, 0.0, None))
    ext = r[:, None] * spread[None, :]
    return (centres - ext).min(axis=0), (centres + ext).max(axis=0)


class Indenter:
    """A rigid indenter: a signed distance function plus what the solver needs around it.

    Subclasses implement :meth:`sdf`, :meth:`bounding_box`, :meth:`translate`,
    :meth:`describe` and the attributes ``tip_z`` [mm] (the z of the tip: the body's
    largest z, its point deepest into the specimen), ``axis`` (unit (3,), the direction
    of motion) and ``radius_mm`` (largest distance of the body from its axis). Build one
    with :meth:`flat`, :meth:`cone`, :meth:`revolved` or :meth:`from_sdf`.
    """

    name: str
    axis: np.ndarray
    radius_mm: float

    # -- interface --------------------------------------------------------------------
    def sdf(self, points: np.ndarray, offset_mm: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
        """Signed distance [mm] and outward unit normal at each point.

        Args:
            points: (n, 3) positions [mm].
            offset_mm: displacement of the body along its axis [mm] (the solver's
                current indenter displacement; the tip is at ``tip_z + offset * axis_z``).

        Returns:
            ``(phi, normal)``: phi (n,) float64, negative inside the body; normal (n, 3)
            float64, the unit gradient of phi (pointing out of the body).
        """
        raise NotImplementedError

    @property
    def tip_z(self) -> float:
        """z of the tip [mm]: the body's largest z (deepest into the specimen), offset 0."""
        raise NotImplementedError

    def bounding_box(self, offset_mm: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
        """(lo (3,), hi (3,)) axis-aligned box [mm] holding the body moved by offset_mm."""
        raise NotImplementedError

    def translate(self, dz_mm: float) -> Indenter:
        """A new indenter moved by ``dz_mm`` along its axis (this one is unchanged)."""
        raise NotImplementedError

    def describe(self) -> dict[str, Any]:
        """Plain-JSON description for provenance (kind, name, geometry, position)."""
        raise NotImplementedError

    @property
    def axis_point_mm(self) -> np.ndarray:
        """A point on the axis the body turns about, at offset 0 [mm] (3,)."""
        raise NotImplementedError

    def phi(self, points: np.ndarray, offset_mm: float = 0.0) -> np.ndarray:
        """Signed distance only [mm]."""
        return self.sdf(points, offset_mm)[0]

    # -- constructors -----------------------------------------------------------------
    @staticmethod
    def revolved(
        profile_rz: Sequence[Sequence[float]] | np.ndarray,
        *,
        origin: Sequence[float] = (0.0, 0.0, 0.0),
        axis: Sequence[float] = _Z_AXIS,
        name: str = "revolved",
        parameters: dict[str, Any] | None = None,
    ) -> RevolvedIndenter:
        """A body of revolution: a closed (r, h) polygon revolved about the axis.

        Args:
            profile_rz: (m, 2) vertices (r, h) [mm], r >= 0 the distance from the axis,
                h the coordinate along the axis from ``origin``; either orientation; the
                closing vertex may be repeated. Edges on r = 0 are the axis (inside).
                h grows along the axis (the direction of motion), so the leading tip is
                at the profile's largest h and the body trails behind at smaller h.
            origin: the point on the axis where h = 0 [mm].
            axis: direction of the axis and of the motion (normalised), default +z.
            name: label for :meth:`describe`.
            parameters: extra provenance (e.g. the diameter a constructor was given).

        Raises:
            InputError: fewer than 3 distinct vertices, r < 0, repeated vertices, zero
                area, or a self-intersecting polygon.
        """
        poly = _validate_profile(profile_rz)
        o = np.array(origin, dtype=np.float64).reshape(-1)
        if o.shape != (3,) or not np.all(np.isfinite(o)):
            raise InputError(
                f"indenter origin {tuple(np.ravel(origin))} is not a finite 3-vector",
                "give the point on the axis where h = 0 as (x, y, z) in mm",
            )
        return RevolvedIndenter(
            profile=poly,
            origin=o,
            axis=_unit_axis(axis),
            name=name,
            parameters=dict(parameters or {}),
        )

    @staticmethod
    def flat(
        diameter_mm: float = 5.0,
        centre_xy: Sequence[float] = (0.0, 0.0),
        tip_z: float = 0.0,
        length_mm: float = 15.0,
        axis: Sequence[float] = _Z_AXIS,
    ) -> RevolvedIndenter:
        """Flat-ended cylinder (the study's flat tip), axis +z (or ``axis``: an implant
        tilted about its tip), flat face at ``tip_z``.

        The face (outward normal +z) faces the bone; the cylinder extends from it to the
        back cap at ``tip_z - length_mm``.

        Args:
            diameter_mm: cylinder diameter [mm], > 0.
            centre_xy: axis position (x, y) [mm].
            tip_z: z of the flat face [mm] (outside the bone at the start: <= 0).
            length_mm: cylinder length [mm], > 0.
        """
        d = _positive(diameter_mm, "diameter_mm", "give the tip diameter in mm, e.g. 5.0")
        L = _positive(length_mm, "length_mm", "give the indenter length in mm, e.g. 15.0")
        R = 0.5 * d
        cx, cy = _xy(centre_xy)
        return Indenter.revolved(
            [(0.0, 0.0), (R, 0.0), (R, -L), (0.0, -L)],
            origin=(cx, cy, float(tip_z)),
            axis=axis,
            name="flat",
            parameters={"diameter_mm": d, "length_mm": L},
        )

    @staticmethod
    def cone(
        diameter_mm: float = 5.0,
        vertex_angle_deg: float = 55.0,
        centre_xy: Sequence[float] = (0.0, 0.0),
        tip_z: float = 0.0,
        length_mm: float = 15.0,
        axis: Sequence[float] = _Z_AXIS,
    ) -> RevolvedIndenter:
        """Conical tip on a cylindrical shank, axis +z (or ``axis``), vertex at ``tip_z``
        pointing along the axis.

        The cone (full included angle ``vertex_angle_deg``) widens from the vertex, back
        towards -z, to the shank's diameter over ``cone_length_mm(diameter, angle)``
        (4.80 mm for 5 mm and 55 deg); the shank continues to the back cap at
        ``tip_z - length_mm``.

        Args:
            diameter_mm: shank diameter [mm], > 0.
            vertex_angle_deg: full vertex angle [deg], in (0, 180).
            centre_xy: axis position (x, y) [mm].
            tip_z: z of the vertex [mm].
            length_mm: total length, vertex to back cap [mm], > the cone length.
        """
        d = _positive(diameter_mm, "diameter_mm", "give the tip diameter in mm, e.g. 5.0")
        ang = float(vertex_angle_deg)
        if not (np.isfinite(ang) and 0.0 < ang < 180.0):
            raise InputError(
                f"vertex_angle_deg = {vertex_angle_deg!r} is outside (0, 180)",
                "give the full included angle of the cone in degrees, e.g. 55",
            )
        L = _positive(length_mm, "length_mm", "give the indenter length in mm, e.g. 15.0")
        R = 0.5 * d
        Lc = cone_length_mm(d, ang)
        if not L > Lc * (1.0 + 1e-9):
            raise InputError(
                f"length_mm = {L:g} does not exceed the cone length {Lc:.4g} mm "
                f"(diameter {d:g} mm, vertex angle {ang:g} deg)",
                f"give length_mm greater than {Lc:.4g}, e.g. {Lc + 10.0:.4g}",
            )
        cx, cy = _xy(centre_xy)
        return Indenter.revolved(
            [(0.0, 0.0), (R, -Lc), (R, -L), (0.0, -L)],
            origin=(cx, cy, float(tip_z)),
            axis=axis,
            name="cone",
            parameters={
                "diameter_mm": d,
                "vertex_angle_deg": ang,
                "cone_length_mm": Lc,
                "length_mm": L,
            },
        )

    @staticmethod
    def from_sdf(
        fn: Callable[[np.ndarray], Any],
        *,
        tip_z: float,
        radius_mm: float,
        name: str,
        centre_xy: Sequence[float] = (0.0, 0.0),
        length_mm: float = math.inf,
        axis: Sequence[float] = _Z_AXIS,
        fd_step_mm: float | None = None,
    ) -> FunctionIndenter:
        """Any body given by a callable SDF (screws, blades, meshed implants).

        Args:
            fn: ``fn(points (n, 3)) -> (phi (n,), normal (n, 3))`` or ``-> phi (n,)``; it
                describes the body at offset 0. Without normals they are taken by central
                finite differences of phi (step ``fd_step_mm``) and normalised.
            tip_z: z of the tip at offset 0 [mm]: the body's largest z.
            radius_mm: largest distance of the body from its axis [mm] (> 0).
            name: label for provenance.
            centre_xy: where the axis crosses z = tip_z, (x, y) [mm].
            length_mm: extent of the body from the tip backwards along the axis [mm]
                (bounding box only; infinite by default). The bounding box is that of
                the cylinder of radius ``radius_mm`` about the axis through
                (cx, cy, tip_z), from there back ``length_mm``.
            axis: direction of motion, default +z.
            fd_step_mm: finite-difference step [mm]; default 1e-6 * max(radius_mm, 1).
        """
        if not callable(fn):
            raise InputError(
                f"from_sdf was given {type(fn).__name__}, not a callable",
                "pass a function points (n, 3) -> phi (n,) or (phi, normal)",
            )
        R = _positive(radius_mm, "radius_mm", "give the body's largest radius in mm")
        L = float(length_mm)
        if not L > 0.0:
            raise InputError(f"length_mm = {length_mm!r} is not positive",
                             "give the body's length along its axis in mm (or leave it out)")
        if not np.isfinite(float(tip_z)):
            raise InputError(f"tip_z = {tip_z!r} is not finite", "give the tip's z in mm")
        step = 1e-6 * max(R, 1.0) if fd_step_mm is None else _positive(
            fd_step_mm, "fd_step_mm", "give a small step in mm, e.g. 1e-6"
        )
        cx, cy = _xy(centre_xy)
        return FunctionIndenter(
            fn=fn,
            base_tip_z=float(tip_z),
            radius_mm=R,
            name=str(name),
            anchor=np.array([cx, cy, float(tip_z)]),
            length_mm=L,
            axis=_unit_axis(axis),
            fd_step_mm=step,
        )


def _positive(value: Any, what: str, fix: str) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise InputError(f"{what} = {value!r} is not a number", fix) from None
    if not (np.isfinite(v) and v > 0.0):
        raise InputError(f"{what} = {value!r} is not a positive finite length", fix)
    return v


def _xy(centre_xy: Sequence[float]) -> tuple[float, float]:
    c = np.asarray(centre_xy, dtype=np.float64).reshape(-1)
    if c.shape != (2,) or not np.all(np.isfinite(c)):
        raise InputError(
            f"centre_xy = {centre_xy!r} is not two finite numbers",
            "give the axis position as (x, y) in mm",
        )
    return float(c[0]), float(c[1])


def _segments_cross(p1, p2, q1, q2) -> bool:
    """True when closed segments p1p2 and q1q2 share a point (collinear overlap too)."""

    def orient(a, b, c):
        return (b[0] - a[0]) * (c[1] - a[1]) - (b[1] - a[1]) * (c[0] - a[0])

    def on_seg(a, b, c):  # c collinear with ab: is it within the box of ab?
        return min(a[0], b[0]) <= c[0] <= max(a[0], b[0]) and min(a[1], b[1]) <= c[1] <= max(
            a[1], b[1]
        )

    d1, d2 = orient(q1, q2, p1), orient(q1, q2, p2)
    d3, d4 = orient(p1, p2, q1), orient(p1, p2, q2)
    if d1 * d2 < 0 and d3 * d4 < 0:
        return True
    return (
        (d1 == 0 and on_seg(q1, q2, p1))
        or (d2 == 0 and on_seg(q1, q2, p2))
        or (d3 == 0 and on_seg(p1, p2, q1))
        or (d4 == 0 and on_seg(p1, p2, q2))
    )


def _validate_profile(profile_rz: Any) -> np.ndarray:
    """(m, 2) float64 CCW polygon, or InputError naming what is wrong and the fix."""
    fix = (
        "give a closed, simple (r, z) polygon with r >= 0 and at least 3 distinct "
        "vertices, e.g. [(0, 0), (2.5, 0), (2.5, -10), (0, -10)] for a 5 mm flat cylinder"
    )
    try:
        p = np.array(profile_rz, dtype=np.float64)
    except (TypeError, ValueError):
        raise InputError("the indenter profile is not an array of (r, z) pairs", fix) from None
    if p.ndim != 2 or p.shape[1] != 2:
        raise InputError(f"the indenter profile has shape {p.shape}, not (m, 2)", fix)
    if not np.all(np.isfinite(p)):
        raise InputError("the indenter profile holds non-finite numbers", fix)
    if p.shape[0] >= 2 and np.array_equal(p[0], p[-1]):
        p = p[:-1]
    if p.shape[0] < 3:
        raise InputError(f"the indenter profile has {p.shape[0]} distinct vertices (< 3)", fix)
    scale = float(np.abs(p).max())
    if scale == 0.0:
        raise InputError("the indenter profile is a single point", fix)
    tiny = 1e-12 * scale
    if np.any(p[:, 0] < -tiny):
        raise InputError(
            f"the indenter profile has a negative radius (r = {p[:, 0].min():g} mm)", fix
        )
    p[:, 0] = np.where(p[:, 0] < tiny, 0.0, p[:, 0])  # snap to the axis exactly
    nxt = np.roll(p, -1, axis=0)
    edge_len = np.hypot(*(nxt - p).T)
    if np.any(edge_len <= tiny):
        k = int(np.argmax(edge_len <= tiny))
        raise InputError(f"the indenter profile repeats vertex {k} ({p[k, 0]:g}, {p[k, 1]:g})", fix)
    area2 = float(np.sum(p[:, 0] * nxt[:, 1] - nxt[:, 0] * p[:, 1]))
    if abs(area2) <= 1e-12 * scale * scale:
        raise InputError("the indenter profile encloses no area (all vertices on a line)", fix)
    m = p.shape[0]
    for i in range(m):
        a0, a1 = p[i], p[(i + 1) % m]
        # adjacent edge folding back onto this one
        b1 = p[(i + 2) % m]
        e0, e1 = a1 - a0, b1 - a1
        if abs(e0[0] * e1[1] - e0[1] * e1[0]) <= 1e-14 * scale * scale and e0 @ e1 < 0:
            raise InputError(
                f"the indenter profile folds back on itself at vertex {(i + 1) % m}", fix
            )
        for j in range(i + 2, m):
            if i == 0 and j == m - 1:
                continue  # adjacent through the closing edge
            if _segments_cross(a0, a1, p[j], p[(j + 1) % m]):
                raise InputError(f"the indenter profile crosses itself (edges {i} and {j})", fix)
    if area2 < 0.0:
        p = p[::-1].copy()
    return p


# ----------------------------------------------------------------------------------------
# Bodies of revolution
# ----------------------------------------------------------------------------------------
@dataclass(frozen=True, eq=False)
class RevolvedIndenter(Indenter):
    """A closed (r, h) polygon revolved about ``axis`` through ``origin`` (exact SDF).

    Attributes:
        profile: (m, 2) vertices (r, h) [mm], counter-clockwise, read-only.
        origin: point on the axis where h = 0 [mm].
        axis: unit direction of the axis and of the motion.
        name: label ("flat", "cone", ...).
        parameters: the constructor's arguments, for provenance.
    """

    profile: np.ndarray
    origin: np.ndarray
    axis: np.ndarray
    name: str = "revolved"
    parameters: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        for a in (self.profile, self.origin, self.axis):
            a.setflags(write=False)

    @property
    def radius_mm(self) -> float:  # type: ignore[override]
        return float(self.profile[:, 0].max())

    @property
    def axis_point_mm(self) -> np.ndarray:
        return np.asarray(self.origin, dtype=np.float64)

    @property
    def tip_z(self) -> float:
        return float(self.bounding_box(0.0)[1][2])

    def bounding_box(self, offset_mm: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
        o = self.origin + float(offset_mm) * self.axis
        return _circle_box(o, self.axis, self.profile[:, 0], self.profile[:, 1])

    def translate(self, dz_mm: float) -> RevolvedIndenter:
        return RevolvedIndenter(
            profile=self.profile.copy(),
            origin=self.origin + float(dz_mm) * self.axis,
            axis=self.axis.copy(),
            name=self.name,
            parameters=dict(self.parameters),
        )

    def describe(self) -> dict[str, Any]:
        return {
            "kind": "revolved",
            "name": self.name,
            "parameters": dict(self.parameters),
            "profile_rz_mm": self.profile.tolist(),
            "origin_mm": self.origin.tolist(),
            "axis": self.axis.tolist(),
            "tip_z_mm": self.tip_z,
            "radius_mm": self.radius_mm,
        }

    def pack(self) -> np.ndarray:
        """Packed float64 parameters for :func:`revolved_sdf_point` (layout: module doc)."""
        m = self.profile.shape[0]
        out = np.empty(PACK_HEADER + 2 * m, dtype=np.float64)
        out[0] = m
        out[1:4] = self.origin
        out[4:7] = self.axis
        out[7] = self.profile[:, 0].max()
        out[8] = self.profile[:, 1].min()
        out[9] = self.profile[:, 1].max()
        out[PACK_HEADER:] = self.profile.reshape(-1)
        return out

    def local_coordinates(
        self, points: np.ndarray, offset_mm: float = 0.0
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(rho, h, radial unit (n, 3)) of points relative to the moved body."""
        p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        a = self.axis
        rel = p - (self.origin + float(offset_mm) * a)
        h = rel @ a
        v = rel - h[:, None] * a
        rho = np.sqrt(np.einsum("ij,ij->i", v, v))
        u = np.empty_like(v)
        on = rho > 0.0
        u[on] = v[on] / rho[on, None]
        u[~on] = _radial_fallback(a)
        return rho, h, u

    def sdf(self, points: np.ndarray, offset_mm: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
        rho, h, u = self.local_coordinates(points, offset_mm)
        poly = self.profile
        m = poly.shape[0]
        n = rho.shape[0]
        best = np.full(n, np.inf)
        bdr = np.zeros(n)
        bdh = np.zeros(n)
        bedge = np.zeros(n, dtype=np.int64)
        bint = np.zeros(n, dtype=bool)
        inside = np.zeros(n, dtype=bool)
        for i in range(m):
            r0, h0 = poly[i]
            r1, h1 = poly[(i + 1) % m]
            # crossing number along the ray towards +r
            if h0 != h1:
                straddle = (h0 > h) != (h1 > h)
                rc = r0 + (h - h0) * (r1 - r0) / (h1 - h0)
                inside ^= straddle & (rho < rc)
            if r0 == 0.0 and r1 == 0.0:
                continue  # on the axis: inside the solid, not surface
            er, eh = r1 - r0, h1 - h0
            el = math.sqrt(er * er + eh * eh)
            wr = rho - r0
            wh = h - h0
            t = (wr * er + wh * eh) / (el * el)
            interior = (t > 0.0) & (t < 1.0)
            # foot inside the edge: perpendicular distance |e x w| / |e|
            d_int = np.abs(er * wh - eh * wr) / el
            # foot at an end: distance to that vertex
            dr = np.where(t <= 0.0, wr, rho - r1)
            dh = np.where(t <= 0.0, wh, h - h1)
            dist = np.where(interior, d_int, np.sqrt(dr * dr + dh * dh))
            closer = dist < best
            best = np.where(closer, dist, best)
            bdr = np.where(closer, dr, bdr)
            bdh = np.where(closer, dh, bdh)
            bint = np.where(closer, interior, bint)
            bedge = np.where(closer, i, bedge)
        d = best
        s = np.where(inside, -1.0, 1.0)
        # outward normals of the edges (CCW polygon: (eh, -er) / |e|)
        e = np.roll(poly, -1, axis=0) - poly
        en = np.stack([e[:, 1], -e[:, 0]], axis=1) / np.sqrt(e[:, 0] ** 2 + e[:, 1] ** 2)[:, None]
        eps = _NORMAL_EPS * max(float(np.abs(poly).max()), 1.0)
        # nearest point inside an edge (or on the surface): the edge's normal, exactly;
        # nearest point a vertex: the unit vector from it, signed
        use_edge = bint | ~(d > eps)
        dsafe = np.where(use_edge, 1.0, d)
        gr = np.where(use_edge, en[bedge, 0], s * bdr / dsafe)
        gh = np.where(use_edge, en[bedge, 1], s * bdh / dsafe)
        normal = gr[:, None] * u + gh[:, None] * self.axis[None, :]
        return s * d, normal


# ----------------------------------------------------------------------------------------
# Any callable SDF
# ----------------------------------------------------------------------------------------
@dataclass(frozen=True, eq=False)
class FunctionIndenter(Indenter):
    """An indenter given by a callable SDF (see :meth:`Indenter.from_sdf`)."""

    fn: Callable[[np.ndarray], Any]
    base_tip_z: float
    radius_mm: float  # type: ignore[assignment]
    name: str
    anchor: np.ndarray
    length_mm: float
    axis: np.ndarray
    fd_step_mm: float
    shift_mm: float = 0.0

    @property
    def tip_z(self) -> float:
        return self.base_tip_z + self.shift_mm * float(self.axis[2])

    @property
    def axis_point_mm(self) -> np.ndarray:
        return np.asarray(self.anchor, dtype=np.float64) + self.shift_mm * np.asarray(self.axis, dtype=np.float64)

    def bounding_box(self, offset_mm: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
        o = self.anchor + (self.shift_mm + float(offset_mm)) * self.axis
        if not math.isfinite(self.length_mm):
            lo = np.full(3, -np.inf)
            hi = np.full(3, np.inf)
            # an infinite body along +z still has finite x, y and a largest z (the tip)
            if np.allclose(self.axis, _Z_AXIS):
                lo[:2] = o[:2] - self.radius_mm
                hi[:2] = o[:2] + self.radius_mm
                hi[2] = o[2]
            return lo, hi
        r = np.array([self.radius_mm, self.radius_mm])
        return _circle_box(o, self.axis, r, np.array([0.0, -self.length_mm]))

    def translate(self, dz_mm: float) -> FunctionIndenter:
        return FunctionIndenter(
            fn=self.fn,
            base_tip_z=self.base_tip_z,
            radius_mm=self.radius_mm,
            name=self.name,
            anchor=self.anchor,
            length_mm=self.length_mm,
            axis=self.axis,
            fd_step_mm=self.fd_step_mm,
            shift_mm=self.shift_mm + float(dz_mm),
        )

    def describe(self) -> dict[str, Any]:
        return {
            "kind": "function",
            "name": self.name,
            "function": getattr(self.fn, "__qualname__", repr(self.fn)),
            "tip_z_mm": self.tip_z,
            "radius_mm": self.radius_mm,
            "length_mm": self.length_mm if math.isfinite(self.length_mm) else None,
            "axis": self.axis.tolist(),
            "shift_mm": self.shift_mm,
        }

    def _call(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray | None]:
        out = self.fn(q)
        if isinstance(out, tuple) and len(out) == 2:
            phi, nrm = out
            nrm = np.asarray(nrm, dtype=np.float64)
            if nrm.shape != q.shape:
                raise InputError(
                    f"indenter {self.name!r}: the SDF returned normals of shape {nrm.shape} "
                    f"for {q.shape[0]} points",
                    "return (phi (n,), normal (n, 3)) or phi (n,) alone",
                )
        else:
            phi, nrm = out, None
        phi = np.asarray(phi, dtype=np.float64).reshape(-1)
        if phi.shape != (q.shape[0],):
            raise InputError(
                f"indenter {self.name!r}: the SDF returned {phi.shape} distances for "
                f"{q.shape[0]} points",
                "return one signed distance per point, shape (n,)",
            )
        return phi, nrm

    def sdf(self, points: np.ndarray, offset_mm: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
        p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        q = p - (self.shift_mm + float(offset_mm)) * self.axis[None, :]
        phi, nrm = self._call(q)
        if nrm is None:
            hstep = self.fd_step_mm
            n = q.shape[0]
            stencil = np.empty((6, n, 3))
            for k in range(3):
                e = np.zeros(3)
                e[k] = hstep
                stencil[2 * k] = q + e
                stencil[2 * k + 1] = q - e
            f = self._call(stencil.reshape(-1, 3))[0].reshape(6, n)
            nrm = np.stack([(f[2 * k] - f[2 * k + 1]) / (2.0 * hstep) for k in range(3)], axis=1)
        norm = np.sqrt(np.einsum("ij,ij->i", nrm, nrm))
        ok = norm > 0.0
        nrm = np.where(ok[:, None], nrm / np.where(ok, norm, 1.0)[:, None], 0.0)
        return phi, nrm


@dataclass(frozen=True, eq=False)
class MeshIndenter(Indenter):
    """A meshed implant: its signed distance sampled on a grid (:mod:`bonesph.sph.mesh_sdf`).

    The mesh's own frame: the implant's axis is the mesh's z axis (x = y = 0), its tip
    (the end that enters the bone first) at the mesh's largest z. The body is placed with
    its tip at ``tip`` and its axis along ``axis`` (the mesh turned from +z onto it), and
    moves along the axis. The grid samples the placed body relative to its tip.

    Attributes:
        grid: the signed distance on a grid, relative to the tip (the placed body
            minus ``tip``).
        tip: the tip's world position at offset 0 [mm] (3,).
        radius_mm: largest distance of a vertex from the axis [mm].
        length_mm: the body's extent behind the tip along the axis [mm].
        name: label; source: the mesh file; mesh_info: triangles, volume, area.
        axis: the unit axis (3,).
    """

    grid: Any
    tip: np.ndarray
    radius_mm: float  # type: ignore[assignment]
    length_mm: float
    name: str = "mesh"
    source: str = ""
    mesh_info: dict[str, Any] = field(default_factory=dict)
    axis: np.ndarray = field(default_factory=lambda: np.array(_Z_AXIS))

    def __post_init__(self) -> None:
        self.tip.setflags(write=False)

    @property
    def tip_z(self) -> float:
        return float(self.tip[2])

    @property
    def axis_point_mm(self) -> np.ndarray:
        return np.array(self.tip, dtype=np.float64)

    def bounding_box(self, offset_mm: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
        o = self.tip + float(offset_mm) * self.axis
        r = self.radius_mm
        return _circle_box(o, self.axis, np.array([r, r]), np.array([-self.length_mm, 0.0]))

    def translate(self, dz_mm: float) -> MeshIndenter:
        return MeshIndenter(grid=self.grid, tip=self.tip + float(dz_mm) * self.axis, radius_mm=self.radius_mm,
                            length_mm=self.length_mm, name=self.name, source=self.source,
                            mesh_info=dict(self.mesh_info), axis=self.axis.copy())

    def describe(self) -> dict[str, Any]:
        g = self.grid
        return {"kind": "mesh", "name": self.name, "source": self.source, "mesh": dict(self.mesh_info),
                "tip_mm": self.tip.tolist(), "axis": self.axis.tolist(), "radius_mm": self.radius_mm,
                "length_mm": self.length_mm,
                "sdf_grid": {"spacing_mm": g.spacing, "band_mm": g.band, "shape_xyz": list(g.shape_xyz)}}

    def sdf(self, points: np.ndarray, offset_mm: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
        p = np.asarray(points, dtype=np.float64).reshape(-1, 3) - self.tip - float(offset_mm) * self.axis
        return self.grid.evaluate(p)

    def pack(self) -> np.ndarray:
        """Packed float64 parameters for :func:`bonesph.sph.grid_sdf.grid_sdf_point`: the
        revolved header (kind -1, the axis point at the tip, the axis, the bounding
        cylinder), then the grid in the world frame at offset 0 (layout: that module's
        docstring)."""
        from bonesph.sph.grid_sdf import G_BAND, G_ORIGIN, G_SHAPE, G_SPACING, G_VALUES, GRID_KIND

        g = self.grid
        nx, ny, nz = g.shape_xyz
        out = np.empty(G_VALUES + nx * ny * nz, dtype=np.float64)
        out[0] = GRID_KIND
        out[1:4] = self.tip
        out[4:7] = self.axis
        out[7] = self.radius_mm
        out[8] = -self.length_mm
        out[9] = 0.0
        out[G_SHAPE:G_SHAPE + 3] = (nx, ny, nz)
        out[G_ORIGIN:G_ORIGIN + 3] = np.asarray(g.origin) + self.tip
        out[G_SPACING] = g.spacing
        out[G_BAND] = g.band
        out[G_VALUES:] = g.phi.reshape(-1)
        return out


def tilted_axis(tilt_deg: float, azimuth_deg: float = 0.0) -> np.ndarray:
    """The unit axis tilted from +z by ``tilt_deg`` towards the azimuth ``azimuth_deg``
    in x-y (0: +x, 90: +y): (sin t cos a, sin t sin a, cos t)."""
    t, a = math.radians(tilt_deg), math.radians(azimuth_deg)
    if not 0.0 <= tilt_deg < 90.0:
        raise InputError(f"tilt {tilt_deg!r} deg is outside [0, 90)",
                         "give the implant axis's angle from the z axis in degrees, e.g. 20")
    return np.array([math.sin(t) * math.cos(a), math.sin(t) * math.sin(a), math.cos(t)])


def rotation_from_z(axis) -> np.ndarray:
    """The rotation matrix turning +z onto the unit ``axis`` about z x axis (identity
    for +z)."""
    a = _unit_axis(axis)
    c = float(a[2])
    k = np.array([-a[1], a[0], 0.0])  # z x a
    s = float(np.linalg.norm(k))
    if s < 1e-15:
        if c > 0:
            return np.eye(3)
        raise InputError("the implant axis points out of the bone (-z)", "tilt it by less than 90 deg")
    k /= s
    K = np.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
    return np.eye(3) + s * K + (1.0 - c) * K @ K


def mesh_indenter(mesh, *, spacing_mm: float, centre_xy: Sequence[float] = (0.0, 0.0), tip_z: float = 0.0,
                  axis: Sequence[float] = _Z_AXIS, name: str = "mesh", source: str = "") -> MeshIndenter:
    """A :class:`MeshIndenter` from a checked mesh (:func:`bonesph.sph.mesh_sdf.load_mesh`),
    its tip at (centre_xy, tip_z), its axis turned from +z onto ``axis``, its SDF sampled
    at ``spacing_mm``."""
    from bonesph.sph.mesh_sdf import mesh_grid_sdf

    v = np.asarray(mesh.vertices, float)
    cx, cy = _xy(centre_xy)
    z_top = float(v[:, 2].max())
    R = rotation_from_z(axis)
    placed = mesh.copy()
    placed.vertices = (v - np.array([0.0, 0.0, z_top])) @ R.T  # the tip at the origin, the axis turned
    grid = mesh_grid_sdf(placed, spacing_mm)
    info = {"triangles": int(len(mesh.faces)), "volume_mm3": float(mesh.volume), "area_mm2": float(mesh.area)}
    return MeshIndenter(grid=grid, tip=np.array([cx, cy, float(tip_z)]), radius_mm=float(np.hypot(v[:, 0], v[:, 1]).max()),
                        length_mm=z_top - float(v[:, 2].min()), name=name, source=source, mesh_info=info,
                        axis=R @ np.array(_Z_AXIS))

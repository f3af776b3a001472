"""Uniaxial compression of a cube of a case's bone: apparent modulus and yield stress.

The physical-sense check of a calibrated bone model (issue 17): the model that indents
must also compress like trabecular bone of its density (Morgan et al. 2003, J Biomech
36:897, modulus-density; Morgan & Keaveny 2001, J Biomech 34:569, yield strains). A
central cube (edge ``size_mm``) of the case's specimen is cut out, its bone particles
(with the case's material and fill rule: partial-volume scale included) pressed between
two frictionless platens along z, the sides free: the top platen is a flat punch wider
than the cube's diagonal (the indentation's own frictionless penalty contact), the
bottom layer sits on rollers (v_z = 0). Both ends slide freely, so a homogeneous cube is
in uniaxial stress (a bonded platen would stiffen a cube by ~10 %). The strain is the
mean displacement of the particles the platen touches over their initial distance to
the bottom layer (the penalty springs' compliance excluded), the stress the platen force
over the cube's face. From the curve:

- E_app: the steepest least-squares slope over a 0.2 % strain window starting anywhere
  between 0 and 1 % (the experiments' "maximum slope" modulus);
- the 0.2 % offset yield point: the first strain past the modulus window where
  sigma <= E_app (eps - 0.002);
- the ultimate stress: the largest stress up to ``strain_end``.

The platen speed ramps up over the first 5 of the default 100 wave transits of the cube
to 3 % strain (half sine), so the load is quasi-static from the start.
"""

from __future__ import annotations

import csv
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np

from bonesph.errors import InputError

__all__ = ["CompressionResult", "compress_cube", "write_compression", "cube_yield_stress"]

#: the offset of the yield point [-]
OFFSET = 0.002
#: width of the modulus window, and the strains its start is searched over [-]
WINDOW = 0.002
WINDOW_STARTS = np.arange(0.0, 0.0101, 0.0005)


@dataclass(frozen=True)
class CompressionResult:
    """The curve and what is read from it.

    Attributes:
        strain, stress_mpa: the platens' engineering strain [-] and force / face [MPa]
            (compression positive), every ``sample_every`` steps.
        modulus_mpa: E_app [MPa]; yield_stress_mpa, yield_strain: the 0.2 % offset yield
            point (NaN when the curve does not reach it); ultimate_stress_mpa: the peak.
        bv_tv: the bone volume fraction of the cube's model (sum phi V, or the
            particles' volume under the study's rule, over the cube's volume).
        cube_mm: edge [mm]; particles; steps; seconds; confined: the side faces on rollers.
    """

    strain: np.ndarray
    stress_mpa: np.ndarray
    modulus_mpa: float
    yield_stress_mpa: float
    yield_strain: float
    ultimate_stress_mpa: float
    bv_tv: float
    cube_mm: float
    particles: int
    steps: int
    seconds: float
    notes: list = field(default_factory=list)
    confined: bool = False

    def as_dict(self) -> dict:
        """JSON-ready numbers (without the curve)."""
        return {"modulus_mpa": self.modulus_mpa, "yield_stress_mpa": self.yield_stress_mpa,
                "yield_strain": self.yield_strain, "ultimate_stress_mpa": self.ultimate_stress_mpa,
                "bv_tv": self.bv_tv, "cube_mm": self.cube_mm, "particles": self.particles, "steps": self.steps,
                "seconds": self.seconds, "confined": self.confined, "notes": list(self.notes)}


def read_curve(strain: np.ndarray, stress: np.ndarray) -> tuple[float, float, float, float]:
    """(E_app, yield stress, yield strain, ultimate stress) of a compression curve (the
    module docstring's definitions; NaN where the curve is too short)."""
    strain = np.asarray(strain, float)
    stress = np.asarray(stress, float)
    best, best_start = -math.inf, 0.0
    for e0 in WINDOW_STARTS:
        sel = (strain >= e0) & (strain <= e0 + WINDOW)
        if sel.sum() < 3:
            continue
        slope = np.polyfit(strain[sel], stress[sel], 1)[0]
        if slope > best:
            best, best_start = float(slope), float(e0)
    if not math.isfinite(best):
        return math.nan, math.nan, math.nan, float(stress.max(initial=math.nan))
    past = strain > best_start + WINDOW
    below = np.flatnonzero(past & (stress <= best * (strain - OFFSET)))
    if below.size == 0:
        return best, math.nan, math.nan, float(stress.max())
    k = int(below[0])
    # interpolate the crossing of sigma and the offset line between samples k-1 and k
    g0 = stress[k - 1] - best * (strain[k - 1] - OFFSET)
    g1 = stress[k] - best * (strain[k] - OFFSET)
    w = g0 / (g0 - g1) if g0 != g1 else 1.0
    eps_y = float(strain[k - 1] + w * (strain[k] - strain[k - 1]))
    sig_y = float(stress[k - 1] + w * (stress[k] - stress[k - 1]))
    return best, sig_y, eps_y, float(stress.max())


def compress_cube(case, specimen, *, size_mm: float = 5.0, strain_end: float = 0.03, transits: float = 100.0,
                  sample_every: int = 5, confined: bool = False,
                  progress: Callable[[int, int], None] | None = None) -> CompressionResult:
    """Compress a central cube of ``specimen`` with ``case``'s bone (see the module).

    Args:
        case: a validated case (its bone material, material file, fill rule, solver).
        specimen: the particle specimen (as ``bonesph run`` builds it).
        size_mm: cube edge [mm] (at most the bone block's smallest edge).
        strain_end: the platens' final strain [-].
        transits: loading time in wave transits of the cube (quasi-static: >> 1).
        sample_every: record the curve every this many steps.
        confined: hold the four side faces' layer on rollers (normal velocity 0): uniaxial
            strain, the confined compression of a bone plug in a rigid sleeve; E_app is
            then the constrained modulus (E (1 - nu) / ((1 + nu) (1 - 2 nu)) of a dense cube).
        progress: called as progress(done_steps, total_steps).

    Raises:
        InputError: a cube larger than the block, one with no bone or no load path.
    """
    import time

    from bonesph.experiment.bone_model import bone_section, crush_setup, partial_volume_scale
    from bonesph.experiment.material_params import bone_params
    from bonesph.specimen.model import BONE
    from bonesph.sph.indenters import Indenter
    from bonesph.sph.model import Loading, build_model
    from bonesph.sph.step import make_stepper

    t0 = time.perf_counter()
    lo_box, hi_box = (np.asarray(b, float) for b in specimen.bone_box_mm)
    edge = float(np.min(hi_box - lo_box))
    if not 0 < size_mm <= edge + 1e-9:
        raise InputError(f"--size {size_mm:g} mm: the cube must fit the bone block ({edge:g} mm across its "
                         "smallest edge)", f"give a size between 1 and {edge:g} mm")
    if not 0 < strain_end <= 0.2:
        raise InputError(f"--strain {strain_end:g} is outside (0, 0.2]", "give a final strain such as 0.03")
    centre = 0.5 * (lo_box + hi_box)
    c_lo, c_hi = centre - 0.5 * size_mm, centre + 0.5 * size_mm
    x_all = np.asarray(specimen.positions, float)
    inside = np.all((x_all >= c_lo) & (x_all < c_hi), axis=1) & (np.asarray(specimen.material_ids) == BONE)
    if not inside.any():
        raise InputError("the central cube holds no bone particle", "give a larger --size")
    x = x_all[inside]
    vols = np.asarray(specimen.volumes, float)[inside]
    phi = np.asarray(specimen.bone_fraction, float)[inside]
    dx = float(specimen.spacing_mm[0])
    bmod, bpar = bone_params(bone_section(case), spacing_mm=dx)
    scale, strain = partial_volume_scale(case, phi, np.ones(x.shape[0], bool), specimen.provenance)
    bpar, fraction = crush_setup(case, bmod, bpar, phi, np.ones(x.shape[0], bool), scale, specimen.provenance)
    z_lo, z_hi = float(x[:, 2].min()), float(x[:, 2].max())
    bottom = np.flatnonzero(x[:, 2] > z_hi - 0.5 * dx)
    if not np.any(x[:, 2] < z_lo + 0.5 * dx) or bottom.size == 0:
        raise InputError("the cube has no bone in its top or bottom layer", "give a larger --size")
    gauge = z_hi - z_lo
    period = transits * size_mm / bpar.wave_speed
    ramp = 5.0 * size_mm / bpar.wave_speed
    speed = strain_end * gauge / (period - 0.5 * ramp)  # the half-sine ramp travels half its time's worth
    platen = Indenter.flat(diameter_mm=2.0 * size_mm, centre_xy=(float(centre[0]), float(centre[1])),
                           tip_z=z_lo - 0.5 * dx)
    axes = np.zeros((x.shape[0], 3), bool)
    axes[bottom, 2] = True
    if confined:  # the side faces' layer slides on rigid walls
        for a in (0, 1):
            lo_a, hi_a = float(x[:, a].min()), float(x[:, a].max())
            axes[(x[:, a] < lo_a + 0.5 * dx) | (x[:, a] > hi_a - 0.5 * dx), a] = True
    held = np.flatnonzero(axes.any(axis=1))
    loading = Loading(indenter=platen, indenter_speed_mm_s=speed, ramp_time_s=ramp, friction_coefficient=0.0,
                      contact_stiffness_n_per_mm=case.solver.contact_stiffness_factor * bpar.youngs_modulus_mpa * dx,
                      contact_radius_mm=0.5 * dx, roller=held, roller_axes=axes[held])
    model = build_model(x, spacing_mm=dx, materials=[("bone", bmod, bpar, np.arange(x.shape[0]))],
                        settings=case.solver.settings(), loading=loading, volumes=vols, stress_scale=scale,
                        strain_scale=strain, bone_fraction=fraction)
    stp = make_stepper(model)
    n_est = int(math.ceil(period / stp.stable_dt()))
    area = size_mm * size_mm
    eps, sig = [0.0], [0.0]
    st = stp.state
    while st.t < period:
        st = stp.step()
        if st.step % sample_every == 0:
            touching = np.flatnonzero(st.f_contact[:, 2] != 0.0)
            d = float(np.mean(st.x[touching, 2] - model.x0[touching, 2])) if touching.size else 0.0
            eps.append(d / gauge)
            sig.append(float(st.indenter_force_n) / area)
        if st.step % 200 == 0:
            stp.check()
            if progress is not None:
                progress(min(st.step, n_est), n_est)
    strain, stress = np.array(eps), np.array(sig)
    e_app, sig_y, eps_y, sig_u = read_curve(strain, stress)
    notes = []
    if not math.isfinite(sig_y):
        notes.append(f"the curve does not reach the 0.2 % offset line by {strain_end:g} strain")
    bone_volume = float((vols * (phi if scale is not None else 1.0)).sum())
    return CompressionResult(strain=strain, stress_mpa=stress, modulus_mpa=float(e_app), yield_stress_mpa=sig_y,
                             yield_strain=eps_y, ultimate_stress_mpa=sig_u, bv_tv=bone_volume / size_mm ** 3,
                             cube_mm=size_mm, particles=int(model.n), steps=int(st.step),
                             seconds=round(time.perf_counter() - t0, 1), notes=notes, confined=confined)


def write_compression(folder: str | Path, res: CompressionResult, title: str = "") -> None:
    """stress_strain.csv, compression.json and stress_strain.png in ``folder``."""
    from bonesph.io.atomic import atomic_path
    from bonesph.io.jsonio import write_json

    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    with atomic_path(folder / "stress_strain.csv") as tmp:
        with open(tmp, "w", newline="", encoding="utf-8") as fh:
            w = csv.writer(fh)
            w.writerow(["strain", "stress_MPa"])
            w.writerows([f"{e:.6g}", f"{s:.6g}"] for e, s in zip(res.strain, res.stress_mpa))
    write_json(folder / "compression.json", res.as_dict())
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(5.5, 4))
    ax.plot(100 * res.strain, res.stress_mpa, lw=1.2, label="model")
    if math.isfinite(res.modulus_mpa):
        e = np.linspace(0, res.strain.max(), 50)
        ax.plot(100 * e, res.modulus_mpa * (e - OFFSET), "k--", lw=0.8, label="0.2 % offset")
    if math.isfinite(res.yield_stress_mpa):
        ax.plot(100 * res.yield_strain, res.yield_stress_mpa, "ro",
                label=f"yield {res.yield_stress_mpa:.2f} MPa at {100 * res.yield_strain:.2f} %")
    ax.set(xlabel="strain [%]", ylabel="stress [MPa]", ylim=(0, 1.15 * max(res.stress_mpa.max(), 1e-9)),
           title=title or f"E_app {res.modulus_mpa:.0f} MPa, BV/TV {res.bv_tv:.3f}")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    with atomic_path(folder / "stress_strain.png") as tmp:
        fig.savefig(tmp, dpi=120)
    plt.close(fig)


def cube_yield_stress(cube: np.ndarray, voxel_mm: float, group: int, fill: float, k: float | None, case) -> float:
    """The 0.2 % offset compressive yield stress along z of the pooled cube [MPa] (its
    ultimate stress when the curve does not reach the offset line by 3 %), the case's
    material and solver with the stress scale phi^k (phi for k None)."""
    from bonesph.specimen.particles import specimen_from_grid
    from bonesph.specimen.pooling import pool_groups

    grid = pool_groups(cube, (voxel_mm,) * 3, group)
    if not np.any(grid.fraction > fill):
        return 0.0
    spec = specimen_from_grid(grid, fill_fraction=fill)
    c = case.model_copy(update={"specimen": case.specimen.model_copy(
        update={"fill_rule": "partial", "partial_exponent": 1.0 if k is None else float(k)})})
    res = compress_cube(c, spec, size_mm=cube.shape[0] * voxel_mm)
    return float(res.yield_stress_mpa if math.isfinite(res.yield_stress_mpa) else res.ultimate_stress_mpa)

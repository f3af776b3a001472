"""Small building blocks shared by the verification cases: lattices, models, drivers."""

from __future__ import annotations

import numpy as np

from bonesph.sph.model import Loading, State, build_model
from bonesph.sph.settings import SolverSettings
from bonesph.sph.step import Stepper, make_stepper

__all__ = ["lattice", "single_material_model", "quasi_static_settings", "case_settings", "OVERRIDES",
           "compress_between_platens", "FrontArrivals"]

#: Settings forced onto every case (benchmarks/stabilisation.py uses it to measure what
#: each stabilisation parameter does to the verification cases). Empty by default.
OVERRIDES: dict = {}


def lattice(nx: int, ny: int, nz: int, dx: float, origin=(0.0, 0.0, 0.0)) -> np.ndarray:
    """Cell-centred cubic lattice, (nx ny nz, 3) positions [mm] from ``origin``."""
    g = [(np.arange(k) + 0.5) * dx + o for k, o in zip((nx, ny, nz), origin)]
    return np.stack(np.meshgrid(*g, indexing="ij"), -1).reshape(-1, 3)


def single_material_model(x: np.ndarray, dx: float, module, params, *, settings: SolverSettings,
                          loading: Loading = Loading()):
    """A model of one material over all particles."""
    return build_model(x, spacing_mm=dx, materials=[("solid", module, params, np.arange(len(x)))],
                       settings=settings, loading=loading)


class FrontArrivals:
    """When a wave front passes each of several stations: the first time a station's
    reading reaches ``level`` (the front's mid-height), interpolated linearly in time
    between the two steps around it. Feed every step's readings to :meth:`update`;
    ``times[k]`` stays None until station k is passed."""

    def __init__(self, stations: int, level: float) -> None:
        self.level = level
        self.times: list = [None] * stations
        self._prev = [0.0] * stations
        self._t = 0.0

    def update(self, t: float, readings) -> None:
        for k, v in enumerate(readings):
            if self.times[k] is None and v >= self.level:
                self.times[k] = self._t + (self.level - self._prev[k]) / (v - self._prev[k]) * (t - self._t)
            self._prev[k] = v
        self._t = t

    @property
    def complete(self) -> bool:
        return None not in self.times


def advance_and_read(stepper: Stepper) -> State:
    """One step, then the state with its arrays current (on a GPU: copied back; the
    cases read particle data every step, so they pay a copy a step there)."""
    stepper.step()
    return stepper.download()


def case_settings(**kw) -> SolverSettings:
    """A case's settings, with :data:`OVERRIDES` applied on top."""
    kw.update(OVERRIDES)
    return SolverSettings(**kw)


def quasi_static_settings(**kw) -> SolverSettings:
    """Settings for slow loading: viscosity on, kernel correction on (thin specimens)."""
    base = dict(kernel_correction=True, av_alpha=1.0, artificial_stress_eps=0.0)
    base.update(kw)
    return case_settings(**base)


def compress_between_platens(module, params, *, nxy: int, nz: int, dx: float, eps_end: float, transits: float,
                             settings: SolverSettings, device: str = "cpu") -> tuple[np.ndarray, np.ndarray]:
    """Uniaxial-stress compression of an nxy x nxy x nz prism between frictionless platens.

    The top layer is driven along +z, the bottom layer is on rollers (v_z = 0), the sides
    are free; the load ramps to logarithmic strain ``eps_end`` over ``transits`` wave
    transits of the height.

    Returns:
        (strain, stress) every 10 steps: compressive logarithmic strain of the gauge
        length between the layers 2.5 dx inside each platen [-], and platen force / area
        [MPa] (compression positive).
    """
    x = lattice(nxy, nxy, nz, dx)
    H = nz * dx
    top = np.flatnonzero(x[:, 2] < dx)
    bottom = np.flatnonzero(x[:, 2] > H - dx)
    T = transits * H / params.wave_speed
    lo = Loading(prescribed=top, prescribed_velocity=np.array([0.0, 0.0, eps_end * H / T]), roller=bottom,
                 roller_axes=np.array([False, False, True]))
    model = single_material_model(x, dx, module, params, loading=lo, settings=settings)
    stp = make_stepper(model, device=device)
    st = stp.state
    xs = model.x0
    g_top = np.flatnonzero(np.abs(xs[:, 2] - 2.5 * dx) < 1e-9)
    g_bot = np.flatnonzero(np.abs(xs[:, 2] - (H - 2.5 * dx)) < 1e-9)
    l0 = float(xs[g_bot, 2].mean() - xs[g_top, 2].mean())
    area = (nxy * dx) ** 2
    eps, sig = [], []
    while st.t < T:
        st = advance_and_read(stp)
        if st.step % 10 == 0:
            ell = float(st.x[g_bot, 2].mean() - st.x[g_top, 2].mean())
            eps.append(-np.log(ell / l0))
            sig.append(float(st.prescribed_force_n[2]) / area)
    return np.array(eps), np.array(sig)

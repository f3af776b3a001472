"""The compiled per-material loop, shared by every material module.

Each material provides one single-source ``stress_update_point``; :class:`MaterialLoops`
compiles it (numba.njit, cached on disk) and the loop that applies it to that material's
particles, in a parallel (prange) and a serial version (small index sets, see
:data:`bonesph.sph.backends.SERIAL_BELOW`). Nothing is compiled, and numba is not
imported, until first use.
"""

from __future__ import annotations

from bonesph.sph.retarget import bind, retarget

__all__ = ["MaterialLoops", "scaled_point"]

# Placeholders of the loop's source: MaterialLoops binds them per material and variant
# (bonesph.sph.retarget.retarget) to the material's compiled point function and to
# numba.prange or range.
_point = None
_prange = range


def _scaled_point_src(sig, D, Wsp, dt, state, p, s, r):
    """The law on one particle of stress scale s and strain scale r (a partial-volume
    particle): ``sig`` holds its apparent stress s sigma; the law updates sigma under the
    rate of deformation r D and the result is scaled back (MaterialLoops.update_range).
    D is scaled in place and restored from the saved entries, so it leaves bit for bit
    as it came (the stress power reads it next)."""
    if s != 1.0:
        inv = 1.0 / s
        for a in range(3):
            for b in range(3):
                sig[a, b] *= inv
    if r != 1.0:
        d00, d01, d02 = D[0, 0], D[0, 1], D[0, 2]
        d10, d11, d12 = D[1, 0], D[1, 1], D[1, 2]
        d20, d21, d22 = D[2, 0], D[2, 1], D[2, 2]
        for a in range(3):
            for b in range(3):
                D[a, b] *= r
    d = _point(sig, D, Wsp, dt, state, p)
    if r != 1.0:
        D[0, 0], D[0, 1], D[0, 2] = d00, d01, d02
        D[1, 0], D[1, 1], D[1, 2] = d10, d11, d12
        D[2, 0], D[2, 1], D[2, 2] = d20, d21, d22
        d /= r
    if s != 1.0:
        for a in range(3):
            for b in range(3):
                sig[a, b] *= s
        d *= s
    return d


def scaled_point(point, name: str):
    """The scaled update calling ``point`` (a material's point function compiled for the
    target), to be compiled for the same target (the CPU loop here, the CUDA material
    kernel in :mod:`bonesph.sph.backends.cuda_kernels`)."""
    return retarget(_scaled_point_src, name, name, _point=point)


def _update_range_loop(sig, D, Wsp, dt, state, p, idx, diss, scale, strain):
    total = 0.0
    for j in _prange(idx.shape[0]):
        i = idx[j]
        d = _point(sig[i], D[i], Wsp[i], dt, state[i], p, scale[i], strain[i])
        diss[i] = d
        total += d
    return total


class MaterialLoops:
    """Compiled versions of one material's ``stress_update_point``.

    Args:
        point: the material's single-source point function.
        n_state: its internal variables per particle.
        name: a short name (distinct per material: it names the cached loops).
    """

    def __init__(self, point, n_state: int, name: str) -> None:
        self.point = point
        self.n_state = n_state
        self.name = name
        self._compiled_point = None
        self._scaled = None
        self._loops: dict[bool, object] = {}

    def compiled_point(self):
        """``numba.njit(inline='never', cache=True)(point)``, built once (its calls to
        registered device functions bound to their CPU versions)."""
        if self._compiled_point is None:
            import numba

            self._compiled_point = numba.njit(inline="never", cache=True)(bind(self.point, "cpu"))
        return self._compiled_point

    def _loop(self, parallel: bool):
        if parallel not in self._loops:
            import numba

            if self._scaled is None:
                self._scaled = numba.njit(inline="never", cache=True)(
                    scaled_point(self.compiled_point(), f"scaled_point_{self.name}"))
            qual = f"update_range_{self.name}_{'parallel' if parallel else 'serial'}"
            fn = retarget(_update_range_loop, qual, qual, _point=self._scaled,
                          _prange=numba.prange if parallel else range)
            self._loops[parallel] = numba.njit(parallel=parallel, cache=True)(fn)
        return self._loops[parallel]

    def update_range(self, sig, D, Wsp, dt, state, p, idx, diss, scale=None, strain=None) -> float:
        """Apply the point function to the particles ``idx`` (in place).

        With ``scale`` (partial-volume particles, :mod:`bonesph.specimen.particles`), sig
        holds each particle's apparent stress s_i sigma_i: the law updates the tissue
        stress sigma_i = sig_i / s_i and the result is scaled back, so the particle
        behaves as the material with every stress parameter (moduli, yield and residual
        stress) times s_i, strains (yield, fracture) unchanged. Exact for the laws here,
        each homogeneous of degree 1 in its stress parameters and stress.

        With ``strain`` r_i as well, the law sees the rate of deformation r_i D_i: the
        particle's uniaxial curve is the material's stretched by s_i in stress and by
        1 / r_i in strain, sigma(eps) = s_i sigma_mat(r_i eps) (modulus s_i r_i E, flow
        stresses s_i sigma_u, yield and fracture strains / r_i; the internal plastic
        strain is r_i times the particle's), and its dissipation is s_i / r_i times the
        law's. The spin is not scaled (a rotation is a rotation). r_i = 1: as before.

        Args:
            sig: stresses of all particles [MPa], shape (n, 3, 3), updated at idx.
            D: rates of deformation [1/s], shape (n, 3, 3).
            Wsp: spins [1/s], shape (n, 3, 3).
            dt: time step [s].
            state: internal variables, shape (n, >= n_state), updated at idx.
            p: packed parameters of the material.
            idx: the particles of this material, int64 shape (m,), each in [0, n) (not
                checked in the loop).
            diss: output, per-particle dissipation of the step per unit volume
                [MPa = mJ/mm^3], shape (n,); written at idx only (times s_i / r_i with scales).
            scale: None, or the stress scale s_i > 0 of every particle, float64 shape (n,).
            strain: None, or the strain scale r_i > 0 of every particle, float64 shape (n,).

        Returns:
            The sum of ``diss[idx]`` [MPa]; weight by particle volumes for an energy [mJ].
        """
        from bonesph.sph.backends import SERIAL_BELOW

        n = sig.shape[0]
        if sig.shape != (n, 3, 3) or D.shape != sig.shape or Wsp.shape != sig.shape:
            raise ValueError(f"sig, D, Wsp must all have shape (n, 3, 3); got {sig.shape}, "
                             f"{D.shape}, {Wsp.shape}")
        if state.ndim != 2 or state.shape[0] != n or state.shape[1] < self.n_state or diss.shape != (n,):
            raise ValueError(f"state must be (n, >={self.n_state}) and diss (n,); got {state.shape}, "
                             f"{diss.shape}")
        scale, strain = _per_particle(scale, n, "scale"), _per_particle(strain, n, "strain")
        return self._loop(idx.shape[0] >= SERIAL_BELOW)(sig, D, Wsp, dt, state, p, idx, diss, scale, strain)


def _per_particle(a, n: int, name: str):
    """``a`` checked to hold one value per particle, or n ones when it is None."""
    if a is None:
        return _ones(n)
    if a.shape != (n,):
        raise ValueError(f"{name} must have shape ({n},), got {a.shape}")
    return a


_ONES: dict = {}


def _ones(n: int):
    """A read-only float64 array of n ones (the scale of a run without partial volume)."""
    import numpy as np

    a = _ONES.get(n)
    if a is None:
        a = np.ones(n)
        a.setflags(write=False)
        _ONES.clear()
        _ONES[n] = a
    return a

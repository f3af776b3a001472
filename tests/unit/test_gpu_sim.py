"""The CUDA path against the CPU path, in Numba's CUDA simulator (no GPU needed).

Reference: the CPU solver (same single-source physics). Both run in float64; the
neighbour lists hold the same pairs, so the states agree to round-off (1e-9 relative).
The simulator needs NUMBA_ENABLE_CUDASIM=1 before numba is imported: a subprocess.
"""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap

import pytest

SCRIPT = textwrap.dedent('''
    import sys
    import numpy as np
    from bonesph.sph.indenters import Indenter
    from bonesph.sph.materials import softened_von_mises as svm
    from bonesph.sph.model import Loading
    from bonesph.sph.step import make_stepper
    from bonesph.verification.setups import lattice, quasi_static_settings, single_material_model

    radius = float(sys.argv[2]) if len(sys.argv) > 2 else 0.0  # nonlocal softening
    par = (svm.SoftenedVonMisesParams(nonlocal_radius_mm=radius, yield_stress_mpa=0.02, fracture_strain=0.01,
                                      residual_stress_mpa=0.005)  # weak: it yields within the 12 steps
           if radius else svm.SoftenedVonMisesParams())
    dx = 0.1
    x = lattice(5, 5, 4, dx)
    bottom = np.flatnonzero(x[:, 2] > 3 * dx)
    crush = len(sys.argv) > 3 and sys.argv[3] == "crush"  # porous particles that crush (crushable_bone)
    punch = Indenter.flat(diameter_mm=0.3, centre_xy=(0.25, 0.25), tip_z=0.0)
    walls = {}
    if radius:  # and the x faces on rollers with wall friction (kick_body's Coulomb wall)
        side = np.flatnonzero(((x[:, 0] < dx) | (x[:, 0] > 4 * dx)) & (x[:, 2] < 3 * dx))
        walls = dict(roller=side, roller_axes=np.array([True, False, False]), roller_friction=0.4)
    lo = Loading(indenter=punch, indenter_speed_mm_s=2000.0, friction_coefficient=0.15,
                 contact_stiffness_n_per_mm=30.0, contact_radius_mm=0.05, fixed=bottom, **walls)
    multires = len(sys.argv) > 3 and sys.argv[3] == "multires"  # particles of two sizes
    settings = quasi_static_settings(artificial_stress_eps=0.0 if multires else 0.3, damping_per_s=1e5,
                                     correction_order=int(sys.argv[1]),
                                     av_reconstruct=crush)  # the crushing run checks the reconstructed viscosity too
    if multires:  # the block on a layer of particles of 2 dx (their own h, 2 h)
        from bonesph.sph.model import build_model
        xc = lattice(3, 3, 2, 2 * dx, origin=(-0.05, -0.05, 4 * dx))
        x = np.concatenate([x, xc])
        nf = x.shape[0] - xc.shape[0]
        vol = np.concatenate([np.full(nf, dx**3), np.full(xc.shape[0], 8 * dx**3)])
        hsc = np.concatenate([np.ones(nf), np.full(xc.shape[0], 2.0)])
        lo = Loading(indenter=punch, indenter_speed_mm_s=2000.0, friction_coefficient=0.15,
                     contact_stiffness_n_per_mm=30.0, contact_radius_mm=0.05,
                     fixed=np.flatnonzero(x[:, 2] > 6 * dx))
        model = build_model(x, spacing_mm=dx, materials=[("bone", svm, par, np.arange(x.shape[0]))],
                            settings=settings, loading=lo, volumes=vol, h_scale=hsc)
    elif crush:
        from bonesph.sph.materials import crushable_bone as cb
        from bonesph.sph.model import build_model
        phi = np.random.default_rng(0).uniform(0.3, 1.0, x.shape[0])
        par = cb.CrushableBoneParams(yield_stress_mpa=0.02, fracture_strain=0.01, residual_stress_mpa=0.005,
                                     densification_exponent=2.0)
        model = build_model(x, spacing_mm=dx, materials=[("bone", cb, par, np.arange(x.shape[0]))],
                            settings=settings, loading=lo, stress_scale=phi**2, bone_fraction=phi)
    else:
        model = single_material_model(x, dx, svm, par, loading=lo, settings=settings)
    cs = make_stepper(model)
    gs = make_stepper(model, device="cuda")
    cpu, gst = cs.state, gs.state
    for _ in range(12):
        cs.step()
        gs.step()
    g = gs.download()
    def rel(a, b):
        return float(np.abs(a - b).max() / max(np.abs(b).max(), 1e-300))
    print("x", rel(g.x, cpu.x)); print("v", rel(g.v, cpu.v)); print("sig", rel(g.sig, cpu.sig))
    print("force", abs(gst.indenter_force_n - cpu.indenter_force_n) / max(abs(cpu.indenter_force_n), 1e-300))
    worst = max(rel(g.x, cpu.x), rel(g.v, cpu.v), rel(g.sig, cpu.sig), rel(g.rho, cpu.rho))
    e = max(abs(gst.energy[k] - cpu.energy[k]) / max(abs(cpu.energy["external_work"]), 1e-300) for k in cpu.energy)
    print("WORST", worst, e, cpu.n_contact, float(cpu.mat[:, 0].max()))
''')


def _simulated(*args: str) -> tuple[float, float, int, float, str]:
    """SCRIPT in the CUDA simulator: (worst state difference, worst energy difference,
    particles in contact, largest plastic strain, stdout)."""
    env = dict(os.environ, NUMBA_ENABLE_CUDASIM="1")
    r = subprocess.run([sys.executable, "-c", SCRIPT, *args], capture_output=True, text=True, env=env, timeout=600)
    assert r.returncode == 0, r.stderr[-3000:]
    worst, e, n_contact, k_max = r.stdout.split("WORST")[1].split()
    return float(worst), float(e), int(n_contact), float(k_max), r.stdout


# second order in the simulator takes 35-80 s: in the slow set (-m slow); on a real GPU
# both orders run in test_real_gpu_matches_cpu (benchmarks/gpu_check.sh)
@pytest.mark.parametrize("order", [1, pytest.param(2, marks=pytest.mark.slow)])
def test_cuda_simulator_matches_cpu(order):
    worst, e, n_contact, _, out = _simulated(str(order))
    assert n_contact > 0, "the punch must touch the block for the contact kernel to be checked"
    assert worst < 1e-9, out
    assert e < 1e-9, out


def test_cuda_simulator_matches_cpu_with_nonlocal_softening():
    """The nonlocal average and its swap around the law (R = 0.15 mm: face and edge
    neighbours), and side walls with friction, on the device against the CPU, on a punch
    that has made the bone yield."""
    worst, e, _, k_max, out = _simulated("1", "0.15")
    assert k_max > 0, "the bone must yield for the nonlocal path to be checked"
    assert worst < 1e-9, out
    assert e < 1e-9, out


def test_cuda_simulator_matches_cpu_with_crushing_bone():
    """crushable_bone (porous particles: the ellipse's return, the state's bone
    fraction, the densification), with the reconstructed viscosity (solver.av_reconstruct),
    on the device against the CPU."""
    worst, e, _, k_max, out = _simulated("1", "0.15", "crush")
    assert k_max > 0, "the bone must yield for the crush to be checked"
    assert worst < 1e-9, out
    assert e < 1e-9, out


def test_cuda_simulator_matches_cpu_with_particles_of_two_sizes():
    """A multi-resolution model (a layer of particles of 2 dx under the block): the
    device's variable-h neighbour search and pair loops against the CPU's Verlet path."""
    worst, e, n_contact, k_max, out = _simulated("1", "0.15", "multires")
    assert n_contact > 0 and k_max > 0, out
    assert worst < 1e-9, out
    assert e < 1e-9, out


@pytest.mark.gpu
@pytest.mark.parametrize("order", [1, 2])
def test_real_gpu_matches_cpu(order):
    """The same comparison on a real CUDA device (run with -m gpu on a GPU machine)."""
    from bonesph.sph.backends import cuda_available

    if os.environ.get("NUMBA_ENABLE_CUDASIM") == "1" or not cuda_available():
        pytest.skip("no CUDA device")
    r = subprocess.run([sys.executable, "-c", SCRIPT, str(order)], capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr[-3000:]
    worst, e = r.stdout.split("WORST")[1].split()[:2]
    # on the device the pair sums run in another order: round-off grows over 12 steps
    assert float(worst) < 1e-9 and float(e) < 1e-9, r.stdout


CATCH = textwrap.dedent('''
    import numpy as np
    from bonesph.sph.backends import cpu_loops
    from bonesph.sph.materials import elastic as le
    from bonesph.sph.step import initial_state, make_stepper
    from bonesph.verification.setups import case_settings, lattice, single_material_model

    x = lattice(4, 4, 4, 0.1)
    model = single_material_model(x, 0.1, le, le.ElasticParams(youngs_modulus_mpa=1000.0, poisson_ratio=0.3, density_t_per_mm3=1e-9), settings=case_settings())
    st = initial_state(model)
    st.x[3] = [5.0, 0.2, 0.2]        # thrown clear
    st.x[7] = [np.nan, 0.0, 0.0]     # NaN: left for the solver's check
    st.v[:] = np.arange(3 * model.n).reshape(-1, 3) * 1e-3
    lo, hi = np.full(3, -1.0), np.full(3, 2.0)
    gs = make_stepper(model, st.copy(), "cuda")
    held_g, ke_g = gs.backend.catch_ejecta(gs.state, lo, hi)
    g = gs.download()
    n = model.n
    ke, held = np.empty(n), np.empty(n)
    v0 = st.v.copy()
    cpu_loops.catch_ejecta(st.x, st.v, st.acc, model.mass, lo, hi, ke, held)
    print("RESULT", held_g, int(held.sum()), ke_g, ke.sum(), 0.5 * model.mass[3] * (v0[3] ** 2).sum(),
          float(np.abs(g.v - st.v).max()))
''')


def test_cuda_simulator_catches_ejecta_like_the_cpu():
    """catch_body on both targets: the one particle outside the box is held (v = 0) and
    its kinetic energy 1/2 m |v|^2 returned; the NaN particle is not touched."""
    env = dict(os.environ, NUMBA_ENABLE_CUDASIM="1")
    r = subprocess.run([sys.executable, "-c", CATCH], capture_output=True, text=True, env=env, timeout=600)
    assert r.returncode == 0, r.stderr[-3000:]
    held_g, held_c, ke_g, ke_c, ke_exact, dv = r.stdout.split("RESULT")[1].split()
    assert int(held_g) == int(held_c) == 1
    assert float(ke_g) == pytest.approx(float(ke_exact), rel=1e-12)
    assert float(ke_c) == pytest.approx(float(ke_exact), rel=1e-12)
    assert float(dv) == 0.0


OWNERSHIP = textwrap.dedent('''
    import numpy as np
    from bonesph.sph.materials import elastic as le
    from bonesph.sph.step import make_stepper
    from bonesph.verification.setups import case_settings, lattice, single_material_model

    x = lattice(4, 4, 4, 0.1)
    par = le.ElasticParams(youngs_modulus_mpa=1000.0, poisson_ratio=0.3, density_t_per_mm3=1e-9)
    model = single_material_model(x, 0.1, le, par, settings=case_settings())
    gs = make_stepper(model, device="cuda")
    cs = make_stepper(model)
    st = gs.download()
    try:
        st.v[0, 0] = 1.0
        print("EDIT_ALLOWED")
    except ValueError:
        print("EDIT_REFUSED")
    for s in (gs, cs):
        s.edit().v[:, 2] = 100.0     # an edit through edit() reaches the device
        s.step()
    print("RESULT", float(np.abs(gs.download().v - cs.state.v).max()), float(np.abs(cs.state.v[:, 2]).max()))
''')


def test_cuda_simulator_state_ownership():
    """On the device the host's arrays are read-only between steps (an edit raises
    instead of being lost); an edit through Stepper.edit() is uploaded before the next
    step, so the device and the CPU advance the same edited state (to round-off,
    1e-9 relative as above)."""
    env = dict(os.environ, NUMBA_ENABLE_CUDASIM="1")
    r = subprocess.run([sys.executable, "-c", OWNERSHIP], capture_output=True, text=True, env=env, timeout=600)
    assert r.returncode == 0, r.stderr[-3000:]
    assert "EDIT_REFUSED" in r.stdout, r.stdout
    diff, vz = map(float, r.stdout.split("RESULT")[1].split())
    assert vz > 50.0, "the edit must reach the CPU state"
    assert diff <= 1e-9 * vz, r.stdout

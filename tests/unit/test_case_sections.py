"""The case-file tables that configure the solver's dataclasses, and the one source of
the stiffness tool's defaults (API, sample and command line)."""

from __future__ import annotations

import dataclasses
import inspect
import tomllib

import numpy as np
import pytest

from bonesph.errors import InputError
from bonesph.sph.settings import SolverSettings

#: a valid value other than the default, for every SolverSettings field
_NON_DEFAULT = {
    "kernel": "wendland_c2", "h_factor": 1.5, "kernel_correction": False, "correction_det_min": 1e-4,
    "correction_min_singular": 0.1, "correction_order": 2, "correction_min_pivot": 1e-4, "av_alpha": 0.5,
    "av_beta": 0.5, "av_reconstruct": True, "artificial_stress_eps": 0.3, "artificial_stress_n": 3, "xsph_eps": 0.5,
    "cfl": 0.2, "mass_scaling": 4.0, "damping_per_s": 10.0, "dtype": "float32",
}
_FIELDS = [f.name for f in dataclasses.fields(SolverSettings)]


def _case(**sections):
    from bonesph.experiment.case import parse_case

    data = {"specimen": {"source": "synthetic", "bv_tv": 0.2, "tb_th_mm": 0.2, "tb_sp_mm": 0.5,
                         "size_mm": [4.0, 4.0, 6.0], "jacket": "none"},
            "indenter": {"diameter_mm": 1.0}, "loading": {"depth_mm": 1.0}}
    data.update(sections)
    return parse_case(data, source="t.toml")


def test_every_solver_setting_has_a_test_value():
    assert set(_NON_DEFAULT) == set(_FIELDS), "give the new SolverSettings field a value in _NON_DEFAULT"
    assert all(_NON_DEFAULT[k] != getattr(SolverSettings(), k) for k in _FIELDS)


@pytest.mark.parametrize("key", _FIELDS)
def test_each_solver_setting_is_a_case_key(key):
    """[solver] key = value reaches SolverSettings; the others keep the dataclass's defaults."""
    case = _case(solver={key: _NON_DEFAULT[key]})
    assert case.solver.settings() == dataclasses.replace(SolverSettings(), **{key: _NON_DEFAULT[key]})


def test_solver_section_defaults_are_the_dataclass_defaults():
    from bonesph.experiment.case import SolverSection

    assert SolverSection().settings() == SolverSettings()
    assert set(SolverSection.model_fields) == set(_FIELDS) | {"contact_stiffness_factor"}


def test_all_solver_settings_reach_the_model():
    """Set together, through the specimen and the model build (bonesph.sph.model)."""
    from bonesph.experiment.assemble import build_experiment
    from bonesph.specimen.model import Specimen

    dx = 0.5
    idx = np.stack(np.meshgrid(np.arange(8), np.arange(8), np.arange(12), indexing="ij"), -1).reshape(-1, 3)
    n = idx.shape[0]
    spec = Specimen(positions=(idx + 0.5) * dx, volumes=np.full(n, dx ** 3), material_ids=np.zeros(n, np.uint8),
                    bone_fraction=np.ones(n, np.float32), lattice_index=idx.astype(np.int32),
                    spacing_mm=(dx, dx, dx), bone_box_mm=((0.0, 0.0, 0.0), (4.0, 4.0, 6.0)))
    case = _case(solver={**_NON_DEFAULT, "contact_stiffness_factor": 2.0})
    exp = build_experiment(case, spec)
    assert exp.model.settings == SolverSettings(**_NON_DEFAULT)
    assert exp.derived["smoothing_length_mm"] == pytest.approx(1.5 * dx)
    assert exp.derived["contact_stiffness_n_per_mm"] == pytest.approx(2.0 * 300.0 * dx)


@pytest.mark.parametrize("solver, message", [
    ({"smoothing_length_factor": 1.3}, "solver.smoothing_length_factor: unknown key"),
    ({"correction_order": 3}, "correction_order = 3 is out of range"),
    ({"kernel": "gauss"}, "kernel 'gauss' is unknown"),
    ({"artificial_stress_n": "4 kN"}, "solver.artificial_stress_n"),  # an exponent: no unit
])
def test_bad_solver_keys_are_named(solver, message):
    with pytest.raises(InputError, match=message):
        _case(solver=solver)


def test_resolved_case_and_example_list_every_solver_key():
    from bonesph.experiment.case import example_case, parse_case, resolved_toml

    resolved = tomllib.loads(resolved_toml(_case()))["solver"]
    assert resolved == {**SolverSettings().as_dict(), "contact_stiffness_factor": 1.0}
    example = tomllib.loads(example_case("flat"))["solver"]
    assert example == resolved
    assert parse_case(tomllib.loads(example_case("cone"))).solver.settings() == SolverSettings()


def test_material_sections_are_the_material_dataclasses():
    from bonesph.experiment.case import BoneSection, ResinSection
    from bonesph.sph.materials.resin import ResinParams
    from bonesph.sph.materials.crushable_bone import CrushableBoneParams

    # the bone section's keys: every field of crushable_bone's parameters (those of
    # softened_von_mises and its two crush fields)
    for section, params, extra in ((BoneSection, CrushableBoneParams, {"model", "crack_band_mm"}),
                                   (ResinSection, ResinParams, set())):
        names = [f.name for f in dataclasses.fields(params)]
        assert [k for k in section.model_fields if k not in extra] == names
        assert {k: section.model_fields[k].default for k in names} == dataclasses.asdict(params())


def test_study_base_sets_solver_keys(shared_data):
    from bonesph.experiment.case import parse_case
    from bonesph.experiment.study import expand_study

    data = {"name": "t", "study": {"specimens": [1, 4], "specimens_csv": str(shared_data / "specimens.csv"),
                                   "seeds": 1},
            "base": {"specimen": {"size_mm": [3.0, 3.0, 4.0], "jacket": "wall", "pool": 4},
                     "indenter": {"diameter_mm": 1.2}, "loading": {"depth_mm": 2.2},
                     "solver": {"correction_order": 2, "h_factor": 1.5}}}
    _, cases = expand_study(data)
    for _, _, case in cases:
        settings = parse_case(case).solver.settings()
        assert settings.correction_order == 2 and settings.h_factor == 1.5
    data["cases"] = [{"specimen_row": 1, "overrides": {"solver": {"correction_order": 1}}}]
    _, [(_, _, case)] = expand_study(data)
    assert parse_case(case).solver.settings() == SolverSettings(h_factor=1.5)
    data["base"]["solver"]["correction_ordr"] = 2
    with pytest.raises(InputError, match="solver.correction_ordr: unknown key"):
        expand_study(data)


# ------------------------------------------------------------------- stiffness defaults
def _cli_defaults(command: str) -> dict:
    import typer

    from bonesph.cli import app

    group = typer.main.get_command(app)
    cmd = group.commands[command] if " " not in command else \
        group.commands[command.split()[0]].commands[command.split()[1]]
    return {p.name: p.default for p in cmd.params}


def _signature_defaults(fn) -> dict:
    return {k: p.default for k, p in inspect.signature(fn).parameters.items() if p.default is not p.empty}


def test_stiffness_defaults_are_one_set():
    """`bonesph stiffness`, stiffness_of_volume and apparent_stiffness: STIFFNESS_DEFAULTS."""
    from bonesph.homogenization import STIFFNESS_DEFAULTS as D
    from bonesph.homogenization import apparent_stiffness
    from bonesph.homogenization.sample import stiffness_of_volume

    expected = {"pool": D.pool, "pooling": D.pooling, "fill_fraction": D.fill_fraction, "bc": D.bc, "nu": D.nu,
                "rtol": D.rtol, "correction_order": D.correction_order}
    cli = _cli_defaults("stiffness")
    assert {k: cli[k] for k in expected} == expected
    assert cli["correction"] == D.kernel_correction and cli["min_singular"] == D.correction_min_singular
    sample = _signature_defaults(stiffness_of_volume)
    assert {k: sample[k] for k in expected} == expected
    assert sample["kernel_correction"] == D.kernel_correction and sample["min_singular"] == D.correction_min_singular
    api = _signature_defaults(apparent_stiffness)
    assert (api["bc"], api["nu"], api["rtol"], api["maxiter"]) == (D.bc, D.nu, D.rtol, D.maxiter)
    assert api["settings"] == D.solver_settings()
    # the solver's own defaults where the stiffness tool keeps them
    assert D.correction_min_singular == SolverSettings().correction_min_singular
    assert D.kernel_correction == SolverSettings().kernel_correction


def test_specimen_cli_pooling_defaults_are_the_librarys():
    from bonesph.specimen.build import PoolingOptions
    from bonesph.specimen.synthetic import DEFAULT_VOXEL_MM

    p = PoolingOptions()
    scan = _cli_defaults("specimen from-scan")
    assert (scan["pool"], scan["fill_fraction"], scan["resin_mm"], scan["resin_bottom"]) == \
        (p.group, p.fill_fraction, p.resin_mm, p.resin_bottom)
    synthetic = _cli_defaults("specimen synthetic")
    assert (synthetic["fill_fraction"], synthetic["resin_mm"], synthetic["resin_bottom"]) == \
        (p.fill_fraction, p.resin_mm, p.resin_bottom)
    # None on the command line: the generated volume's DEFAULT_VOXEL_MM, or with --like the scan's own
    assert synthetic["voxel_size"] is None
    from typer.testing import CliRunner

    from bonesph.cli import app

    assert f"{DEFAULT_VOXEL_MM}" in CliRunner().invoke(app, ["specimen", "synthetic", "--help"]).output

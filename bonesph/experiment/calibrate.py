"""``bonesph calibrate``: fit the bone's material parameters to measured forces.

Objective: the mean absolute percentage error of the predicted forces at every 1 mm
(after the 5 N re-zeroing) against the measured ones, over the calibration specimens
(the study's criterion: below 20 %). A study with several microstructure seeds is scored
on each specimen's median over its seeds, as ``bonesph stats`` scores a study.

Search: a parallel compass (pattern) search in the logarithms of the parameters
(Torczon 1997, SIAM J Optim 7:1): from the current point every parameter is tried one
step up and one step down, all trials at once through Dask; the best trial becomes the
new point, or the step halves when none improves; it stops at ``max_iterations`` or when
the step falls below 5 %.

The stress scale is closed-form. The model is rate-independent and its default loading
scales with the wave speed, so multiplying E, f_y and f_r by s (eps_f, nu, rho kept)
multiplies every force by s on the same trajectory (tests/regression/test_run.py checks
it to round-off). When E, f_y and f_r are all fitted, the search runs over the shape
(E / f_y, f_r / f_y and eps_f, whichever are fitted) and every trial's scale s is then
chosen to minimise the error of s F(d), re-zeroed again at 5 N: one simulation per trial
and specimen covers the whole scale axis. The resin does not scale, so calibrate with
``jacket = "wall"`` (or accept that the jacket's stiffness is fixed).
"""

from __future__ import annotations

import copy
import csv
import math
from pathlib import Path
from typing import Callable

import numpy as np

from bonesph.errors import InputError

__all__ = ["calibrate", "PARAMETERS"]

#: flag name -> [materials.bone] key
PARAMETERS = {"E": "youngs_modulus_mpa", "f_y": "yield_stress_mpa", "eps_f": "fracture_strain",
              "f_r": "residual_stress_mpa"}
_SCALED = ("E", "f_y", "f_r")


def _case_bone(case: dict) -> dict:
    """The case's whole [materials.bone] table: its material file's when it names one
    (which is what a run uses), else its own."""
    from bonesph.experiment.bone_model import bone_section
    from bonesph.experiment.case import parse_case

    return bone_section(parse_case(case)).model_dump()


def _bone_defaults(case: dict) -> dict:
    """The starting point: the four parameters of the bone the case runs with."""
    b = _case_bone(case)
    return {k: float(b[PARAMETERS[k]]) for k in PARAMETERS}


def _trial_case(case: dict, params: dict) -> dict:
    """The case with the trial's parameters: the bone table inline (the case's own, or its
    material file's, with the four parameters replaced) and no material file, since a
    file would take precedence over an inline table (bone_model.bone_section)."""
    c2 = copy.deepcopy(case)
    bone = _case_bone(case)
    for key, flag in PARAMETERS.items():
        bone[flag] = float(params[key])
    mats = {k: v for k, v in c2.get("materials", {}).items() if k != "file"}
    mats["bone"] = bone
    c2["materials"] = mats
    return c2


def _shape_to_params(theta: dict, base: dict, scale_free: bool) -> dict:
    """Search coordinates (logs) -> the four parameters (before the closed-form scale)."""
    p = dict(base)
    if scale_free:  # f_y stays the base's; the scale is solved per trial
        if "E_over_fy" in theta:
            p["E"] = base["f_y"] * math.exp(theta["E_over_fy"])
        if "fr_over_fy" in theta:
            p["f_r"] = base["f_y"] * math.exp(theta["fr_over_fy"])
        if "eps_f" in theta:
            p["eps_f"] = math.exp(theta["eps_f"])
        # keep E / f_y and f_r / f_y of the base for the ratios not fitted
    else:
        for k, v in theta.items():
            p[k] = math.exp(v)
    return p


def _score(scale: float, curves: list[tuple], measured, zero_force_n: float) -> float:
    """MAPE [%] of the predicted forces scaled by ``scale`` (re-zeroed again). Where a
    specimen has several curves (microstructure seeds) its prediction is their median at
    each mm over the curves that reach it, as in the study's predicted_forces.csv, which
    is what ``bonesph stats`` scores."""
    from bonesph.analysis.curve import processed_curve

    at: dict = {}  # (row, mm) -> forces of the curves that reach it
    for row, d, f in curves:
        proc = processed_curve(d, scale * f, zero_force_n=zero_force_n)
        for p in proc["forces_at_mm"]:
            at.setdefault((row, round(p["displacement_mm"], 6)), []).append(p["force_n"])
    errs = []
    for row in dict.fromkeys(r for r, _, _ in curves):
        sel = measured.specimen == row
        for dm, fm in zip(measured.displacement_mm[sel], measured.force_n[sel]):
            fs = at.get((row, round(float(dm), 6)))
            fp = float(np.median(fs)) if fs else 0.0  # a point no curve reaches counts 100 %
            errs.append(abs(fp - fm) / abs(fm))
    return 100.0 * float(np.mean(errs)) if errs else math.inf


def _best_scale(curves, measured, zero_force_n: float) -> tuple[float, float]:
    """(s, MAPE) minimising the error over s: a log grid, then golden-section refinement."""
    grid = np.exp(np.linspace(math.log(0.02), math.log(200.0), 121))
    errs = [_score(s, curves, measured, zero_force_n) for s in grid]
    k = int(np.argmin(errs))
    a, b = grid[max(k - 1, 0)], grid[min(k + 1, grid.size - 1)]
    g = (math.sqrt(5) - 1) / 2
    c, d = b - g * (b - a), a + g * (b - a)
    fc, fd = _score(c, curves, measured, zero_force_n), _score(d, curves, measured, zero_force_n)
    for _ in range(30):
        if fc < fd:
            b, d, fd = d, c, fc
            c = b - g * (b - a)
            fc = _score(c, curves, measured, zero_force_n)
        else:
            a, c, fc = c, d, fd
            d = a + g * (b - a)
            fd = _score(d, curves, measured, zero_force_n)
    s = 0.5 * (a + b)
    e = _score(s, curves, measured, zero_force_n)
    if errs[k] < e:
        s, e = float(grid[k]), float(errs[k])
    return float(s), float(e)


def calibrate(data: dict, measured_path: str | Path, out: str | Path, *, fit=("E", "f_y", "eps_f", "f_r"),
              scheduler: str | None = None, max_iterations: int = 4, initial_step: float = math.log(2.0),
              echo: Callable[[str], None] = print, client=None, device: str = "cpu") -> dict:
    """Fit the bone parameters ``fit`` to the measured forces (module docstring).

    Writes ``out/fitted_material.toml`` (a material file for ``[materials] file = ...``),
    ``out/trials.csv`` (the history), ``out/convergence.png``, and the trial runs under
    ``out/trials/``.

    Returns:
        {"parameters", "mape_percent", "trials", "iterations", "history"}.
    """
    from bonesph.analysis.agreement import read_forces
    from bonesph.experiment.records import read_force_log
    from bonesph.io.jsonio import write_json
    from bonesph.experiment.study import dask_client, expand_study, run_cases

    fit = tuple(fit)
    bad = [f for f in fit if f not in PARAMETERS]
    if bad or not fit:
        raise InputError(f"--fit {','.join(fit)}: unknown parameter(s) {', '.join(bad) or '(none given)'}",
                         f"choose from {', '.join(PARAMETERS)}")
    settings, cases = expand_study(data)
    measured = read_forces(measured_path)
    rows = set(int(r) for r in measured.specimen)
    cal = [c for c in cases if c[1] in rows]
    if not cal:
        raise InputError(f"none of the study's specimens has measured forces in {measured_path}",
                         "calibrate on a study whose specimens appear in the measured file")
    for _, _, c in cal:
        if c.get("specimen", {}).get("jacket", "particles") == "particles" and all(f in fit for f in _SCALED):
            echo("note: the resin jacket's modulus does not scale with the bone's; the closed-form stress scale "
                 "is exact only with jacket = 'wall' or 'none'")
            break
    zero_force_n = float(cal[0][2].get("loading", {}).get("zero_force_n", 5.0))
    base = _bone_defaults(cal[0][2])
    bone_table = _case_bone(cal[0][2])  # the keys not fitted (nu, rho, crack band, ...) go into the result
    scale_free = all(f in fit for f in _SCALED)
    theta = {}
    if scale_free:
        if "E" in fit and "f_y" in fit:
            theta["E_over_fy"] = math.log(base["E"] / base["f_y"])
        if "f_r" in fit:
            theta["fr_over_fy"] = math.log(base["f_r"] / base["f_y"])
        if "eps_f" in fit:
            theta["eps_f"] = math.log(base["eps_f"])
    else:
        theta = {k: math.log(base[k]) for k in fit}
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    own = client is None
    client = client or dask_client(scheduler)
    history: list[dict] = []

    def evaluate(points: list[dict]) -> list[dict]:
        """Run every point on every calibration specimen (all at once); score them."""
        batch = []
        for th in points:
            k = len(history) + len(batch)
            params = _shape_to_params(th, base, scale_free)
            trial_cases = []
            for name, row, c in cal:
                trial_cases.append((f"trial{k:03d}-{name}", row, _trial_case(c, params)))
            batch.append((k, th, params, trial_cases))
        allcases = [tc for b in batch for tc in b[3]]
        summaries, failures = run_cases(client, allcases, out / "trials", retries=settings["retries"],
                                        device=device, echo=echo, tag="runs")
        results = []
        for k, th, params, tcs in batch:
            if any(n in failures for n, _, _ in tcs):
                rec = {"trial": k, "theta": th, **{f: params[f] for f in PARAMETERS}, "scale": None,
                       "mape_percent": math.inf, "failed": True}
            else:
                curves = []
                for n, row, _ in tcs:
                    log = read_force_log(out / "trials" / "runs" / n / "force_displacement.csv")
                    curves.append((row, log["displacement_mm"], log["force_N"]))
                if scale_free:
                    s, err = _best_scale(curves, measured, zero_force_n)
                else:
                    s, err = 1.0, _score(1.0, curves, measured, zero_force_n)
                scaled = {f: params[f] * (s if f in _SCALED else 1.0) for f in PARAMETERS}
                rec = {"trial": k, "theta": th, **scaled, "scale": s, "mape_percent": err, "failed": False}
            history.append(rec)
            results.append(rec)
            _save_progress(out, history, measured_path, fit, bone_table)
            echo(f"trial {k}: E {rec['E']:.4g} MPa, f_y {rec['f_y']:.4g} MPa, eps_f {rec['eps_f']:.4g}, "
                 f"f_r {rec['f_r']:.4g} MPa -> mean force error {rec['mape_percent']:.1f} %")
        return results

    try:
        best = evaluate([theta])[0]
        step = initial_step
        it = 0
        while it < max_iterations and step >= math.log(1.05) and theta:
            it += 1
            pts = []
            for k in theta:
                for sign in (+1, -1):
                    th = dict(best["theta"])
                    th[k] += sign * step
                    pts.append(th)
            res = evaluate(pts)
            cand = min(res, key=lambda r: r["mape_percent"])
            if cand["mape_percent"] < best["mape_percent"]:
                best = cand
            else:
                step /= 2
            echo(f"iteration {it}: best mean force error {best['mape_percent']:.1f} % (step x{math.exp(step):.3g})")
    finally:
        if own:
            client.close()
    params = {PARAMETERS[f]: best[f] for f in PARAMETERS}
    _save_progress(out, history, measured_path, fit, bone_table)
    result = {"parameters": params, "mape_percent": best["mape_percent"], "best_trial": best["trial"],
              "trials": len(history), "fit": list(fit), "specimens": sorted(rows),
              "history": [{k: v for k, v in h.items() if k != "theta"} for h in history]}
    write_json(out / "calibration.json", result)
    return result


def _save_progress(out: Path, history: list[dict], measured, fit, bone_table: dict) -> None:
    """The best trial so far as the material file (the calibration's bone table with the
    fitted parameters), the history and its plot (after every trial, so a stopped
    calibration leaves its best result)."""
    ok = [h for h in history if not h.get("failed")]
    if ok:
        best = min(ok, key=lambda h: h["mape_percent"])
        table = {k: v for k, v in bone_table.items() if v is not None}
        table.update({PARAMETERS[f]: float(best[f]) for f in PARAMETERS})
        _write_material(out / "fitted_material.toml", table, best, measured, fit)
    _write_history(out / "trials.csv", history)
    _plot_history(out / "convergence.png", history)


def _write_material(path: Path, params: dict, best: dict, measured, fit) -> None:
    from bonesph.io.atomic import atomic_path

    lines = ["# bonesph calibrate: fitted bone parameters",
             f"# measured forces: {measured}; fitted: {', '.join(fit)}",
             f"# mean absolute force error {best['mape_percent']:.2f} % (trial {best['trial']})",
             "# use it in a case or study: [materials] file = \"fitted_material.toml\"", "",
             "[materials.bone]"]
    from bonesph.experiment.case import _toml_value

    lines += [f"{k} = {_toml_value(v)}" for k, v in params.items()]
    with atomic_path(path) as tmp:
        tmp.write_text("\n".join(lines) + "\n", encoding="utf-8")


def _write_history(path: Path, history: list[dict]) -> None:
    from bonesph.io.atomic import atomic_path

    cols = ["trial", "E", "f_y", "eps_f", "f_r", "scale", "mape_percent", "failed"]
    with atomic_path(path) as tmp:
        with open(tmp, "w", newline="", encoding="utf-8") as fh:
            w = csv.writer(fh)
            w.writerow(cols)
            for h in history:
                w.writerow([h.get(c) for c in cols])


def _plot_history(path: Path, history: list[dict]) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from bonesph.io.atomic import atomic_path

    err = np.array([h["mape_percent"] for h in history], float)
    fig, ax = plt.subplots(figsize=(6, 4))
    ax.plot(np.arange(err.size), err, "o", label="trial")
    ax.plot(np.arange(err.size), np.minimum.accumulate(err), "-", label="best so far")
    ax.axhline(20, color="0.5", ls="--", lw=0.8, label="study criterion 20 %")
    ax.set(xlabel="trial", ylabel="mean absolute force error [%]", title="calibration")
    ax.grid(alpha=0.3)
    ax.legend()
    fig.tight_layout()
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=120)
    plt.close(fig)

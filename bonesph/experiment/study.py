"""``bonesph study``: a set of indentation cases (specimens x tips x parameters) run
through Dask, collected into the study's predicted forces and, when measured forces are
given, its agreement statistics.

The study file (TOML)::

    name = "kulper2017"
    [study]
    specimens = [1, 2, 3, 4, 5, 6]      # rows of specimens_csv (default: all)
    specimens_csv = "specimens.csv"      # default: the study's six (shipped with bonesph)
    measured = "forces.csv"              # optional: measured forces -> statistics report
    retries = 1                          # a failed case is retried this often, then reported
    seeds = 5                            # synthetic bone: each case at seeds 0-4 (or a list)
    [base]                               # any case keys, applied to every case
    specimen = { size_mm = [10, 10, 20], pool = 8, jacket = "wall" }
    loading = { depth_mm = 10 }
    solver = { correction_order = 2 }    # any SolverSettings field (`bonesph run --example flat`)
    [[cases]]                            # optional: explicit cases instead of the table rows
    name = "s1-flat-soft"
    specimen_row = 1
    tip = "flat"
    overrides = { materials = { bone = { yield_stress_mpa = 20 } } }

Every table row becomes a synthetic block matched to its morphometry (or, with
``[base.specimen] source = "scan"``, the user's scans), with the tip the table gives
('sharp' = the 55-degree cone). The specimens are built once each (in parallel) and
saved under ``specimens/``; case runs go to ``cases/<name>/``; a re-run skips complete
cases and resumes interrupted ones. A synthetic case runs at every seed (``<name>-seed<S>``;
default 5 seeds, except a case that sets its own ``specimen.seed``): ``predicted_forces.csv``
holds the median over a specimen's cases, ``predicted_bands.csv`` the 5th percentile,
median and 95th percentile per mm, and the report draws the whole curves with their band.
Running on a cluster: start a Dask scheduler and
workers (by hand, or with dask-jobqueue's SLURMCluster / PBSCluster, one worker per node
with its cores as threads) and pass ``--scheduler tcp://host:8786``.
"""

from __future__ import annotations

import copy
import json
import os
import tomllib
import traceback
import weakref
from pathlib import Path
from typing import Any, Callable

import numpy as np

from bonesph.errors import InputError

__all__ = ["load_study", "expand_study", "run_study", "dask_client", "TIP_NAMES"]

#: specimens.csv tip names -> case tips
TIP_NAMES = {"flat": "flat", "sharp": "cone", "cone": "cone", "conical": "cone"}

_STUDY_KEYS = {"specimens", "specimens_csv", "measured", "retries", "seeds"}
#: synthetic specimens per case when [study] gives no seeds: prediction bands over the
#: microstructure (a case that sets its own specimen.seed runs once)
DEFAULT_SEEDS = 5


def _seeds(st: dict) -> list[int]:
    """[study] seeds: a count n (seeds 0..n-1) or a list of seeds."""
    v = st.get("seeds", DEFAULT_SEEDS)
    seeds = list(range(v)) if isinstance(v, int) and not isinstance(v, bool) else v
    if (not isinstance(seeds, list) or not seeds or any(not isinstance(x, int) or isinstance(x, bool) or x < 0
                                                         for x in seeds) or len(set(seeds)) != len(seeds)):
        raise InputError(f"[study] seeds = {v!r} is neither a positive count nor a list of distinct seeds >= 0",
                         "give seeds = 5 (seeds 0-4) or seeds = [0, 3, 7]")
    return seeds


def load_study(path: str | Path) -> dict:
    """Read a study file into a plain dict (validated when expanded)."""
    path = Path(path)
    if not path.is_file():
        raise InputError(f"study file {path} does not exist", "give the path of a study .toml")
    try:
        data = tomllib.loads(path.read_text(encoding="utf-8"))
    except tomllib.TOMLDecodeError as exc:
        raise InputError(f"{path}: not valid TOML: {exc}", "fix the syntax at that line") from None
    data["_base_dir"] = str(path.resolve().parent)
    return data


def _merge(a: dict, b: dict) -> dict:
    out = copy.deepcopy(a)
    for k, v in b.items():
        if isinstance(v, dict) and isinstance(out.get(k), dict):
            out[k] = _merge(out[k], v)
        else:
            out[k] = copy.deepcopy(v)
    return out


def _abs(base: Path, p: str | None) -> str | None:
    if p is None:
        return None
    q = Path(p)
    return str(q if q.is_absolute() else (base / q).resolve())


def expand_study(data: dict) -> tuple[dict, list[tuple[str, int, dict]]]:
    """The study settings and its cases as (name, specimen row, case dict).

    Raises:
        InputError: unknown keys, rows missing from the table, invalid cases.
    """
    from bonesph.experiment.case import SHARED_SPECIMENS_CSV, parse_case

    base_dir = Path(data.get("_base_dir", "."))
    unknown = set(data) - {"name", "study", "base", "cases", "_base_dir"}
    if unknown:
        raise InputError(f"study file: unknown key(s) {', '.join(sorted(unknown))}",
                         "use name, [study], [base] and [[cases]]")
    st = dict(data.get("study", {}))
    bad = set(st) - _STUDY_KEYS
    if bad:
        raise InputError(f"[study]: unknown key(s) {', '.join(sorted(bad))}",
                         f"use {', '.join(sorted(_STUDY_KEYS))}")
    csv_path = _abs(base_dir, st.get("specimens_csv")) or str(SHARED_SPECIMENS_CSV)
    seeds = _seeds(st)
    settings = {"name": data.get("name", "study"), "specimens_csv": csv_path,
                "measured": _abs(base_dir, st.get("measured")), "retries": int(st.get("retries", 1)),
                "seeds": seeds}
    table = _specimen_rows(csv_path)
    base = copy.deepcopy(data.get("base", {}))
    for key in ("path", "specimens_csv"):
        if key in base.get("specimen", {}):
            base["specimen"][key] = _abs(base_dir, base["specimen"][key])
    if "file" in base.get("materials", {}):
        base["materials"]["file"] = _abs(base_dir, base["materials"]["file"])
    if "cases" in data:
        entries = data["cases"]
    else:
        rows = st.get("specimens", sorted(table))
        entries = [{"specimen_row": int(r)} for r in rows]
    cases = []
    for e in entries:
        e = dict(e)
        row = int(e.pop("specimen_row", 0)) or None
        if row is not None and row not in table:
            raise InputError(f"specimen {row} is not in {csv_path}", f"choose from {sorted(table)}")
        tip = e.pop("tip", None) or (table[row]["tip"] if row else "flat")
        if tip not in TIP_NAMES:
            raise InputError(f"tip {tip!r} is unknown", "use flat or sharp/cone")
        overrides = e.pop("overrides", {})
        name = e.pop("name", None) or f"specimen{row}-{TIP_NAMES[tip]}"
        if e:
            raise InputError(f"case {name}: unknown key(s) {', '.join(sorted(e))}",
                             "a [[cases]] entry takes name, specimen_row, tip and overrides")
        case = _merge(base, overrides)
        case["name"] = name
        case.setdefault("indenter", {})["tip"] = TIP_NAMES[tip]
        spec = case.setdefault("specimen", {})
        synthetic = spec.get("source", "synthetic") == "synthetic"
        if synthetic and row is not None and "bv_tv" not in spec:
            spec["specimen_row"] = row
            spec["specimens_csv"] = csv_path
        from bonesph.experiment.assemble import precheck

        precheck(parse_case(case, source=f"study case {name}"))  # validate now, before any computing
        if synthetic and len(seeds) > 1 and ("seeds" in st or "seed" not in spec):
            for sd in seeds:
                c = copy.deepcopy(case)
                c["name"] = f"{name}-seed{sd}"
                c["specimen"]["seed"] = sd
                cases.append((c["name"], row, c))
        else:
            if synthetic and len(seeds) == 1 and ("seeds" in st or "seed" not in spec):
                spec["seed"] = seeds[0]
            cases.append((name, row, case))
    names = [c[0] for c in cases]
    if len(set(names)) != len(names):
        raise InputError("two study cases have the same name", "give each [[cases]] entry its own name")
    return settings, cases


def _specimen_rows(path: str) -> dict[int, dict]:
    import csv

    try:
        lines = [ln for ln in Path(path).read_text(encoding="utf-8").splitlines()
                 if ln.strip() and not ln.lstrip().startswith("#")]
    except OSError as exc:
        raise InputError(f"cannot read the specimen table {path}: {exc}", "give [study] specimens_csv") from None
    return {int(r["specimen"]): r for r in csv.DictReader(lines)}


#: Set for the worker processes of a local cluster: the cores each one's compiled loops
#: may use (the machine's cores shared among the workers).
_THREADS_ENV = "BONESPH_WORKER_THREADS"

#: Clients of the local clusters dask_client started (stopped on an interrupt).
_OWN_CLUSTERS: "weakref.WeakSet" = weakref.WeakSet()


def dask_client(scheduler: str | None, n_workers: int | None = None):
    """A Dask client: the given scheduler, or a local cluster of n_workers worker
    processes (default one per core), each running one case at a time with its compiled
    loops on cores // n_workers threads."""
    from dask.distributed import Client, LocalCluster

    if scheduler:
        try:
            return Client(scheduler, timeout="20s")
        except (OSError, TimeoutError) as exc:
            raise InputError(f"cannot reach the Dask scheduler {scheduler}: {exc}",
                             "start it (dask scheduler) or leave --scheduler out for a local cluster") from None
    cores = max(1, os.cpu_count() or 1)
    n = n_workers or cores
    # the nannies set the variable in every worker they start, restarts included
    cluster = LocalCluster(n_workers=n, threads_per_worker=1, processes=True, dashboard_address=None,
                           silence_logs=40, env={_THREADS_ENV: str(max(1, cores // n))})
    client = Client(cluster)
    _OWN_CLUSTERS.add(client)
    return client


def _threads_for_worker() -> int:
    """Threads for the compiled loops of a task on this worker: the local cluster's share
    of the cores, else the worker's own thread count (an external cluster: give each
    worker as many threads as cores it owns, e.g. dask-jobqueue's ``cores``)."""
    if os.environ.get(_THREADS_ENV, "").isdigit():
        return max(1, int(os.environ[_THREADS_ENV]))
    try:
        from dask.distributed import get_worker

        return max(1, int(get_worker().state.nthreads))
    except (ImportError, ValueError, AttributeError):
        return max(1, os.cpu_count() or 1)


def build_specimen_task(case: dict, path: str) -> str:
    """Dask task: build the case's specimen once and save it (kept when present)."""
    from bonesph.experiment.assemble import build_specimen
    from bonesph.experiment.case import parse_case
    from bonesph.io.specimen_file import save_specimen

    if not Path(path).exists():
        import numba

        numba.set_num_threads(min(numba.config.NUMBA_NUM_THREADS, _threads_for_worker()))
        save_specimen(path, build_specimen(parse_case(case), command="bonesph study"))
    return path


def case_status(folder: Path) -> tuple[str | None, dict | None]:
    """A case folder's run.json status (None: no record) and its summary when the run is
    complete (the test by which a study skips a case and --collect-only takes it)."""
    rec = folder / "run.json"
    if not rec.exists():
        return None, None
    status = json.loads(rec.read_text()).get("status")
    if status == "complete" and (folder / "summary.json").exists():
        return status, json.loads((folder / "summary.json").read_text())
    return status, None


def run_case_task(case: dict, folder: str, device: str = "cpu") -> dict:
    """Dask task: run one case into ``folder`` (resumed when it has a checkpoint, skipped
    when complete); returns its summary."""
    import numba

    from bonesph.experiment.case import parse_case
    from bonesph.experiment.run import run_case

    numba.set_num_threads(min(numba.config.NUMBA_NUM_THREADS, _threads_for_worker()))
    folder_p = Path(folder)
    status, summary = case_status(folder_p)
    if summary is not None:
        return summary
    if status is not None and not (folder_p / "checkpoint.h5").exists():  # a failed run without a checkpoint
        import shutil

        shutil.rmtree(folder_p)
    resume = (folder_p / "checkpoint.h5").exists()
    return run_case(parse_case(case), folder_p, device=device, resume=resume, echo=lambda s: None,
                    command="bonesph study", progress=False)


def case_on_file(case: dict, path) -> dict:
    """The case with its specimen read from the built specimen file at ``path``."""
    from bonesph.experiment.case import RUN_SPECIMEN_KEYS

    c = copy.deepcopy(case)
    keep = {k: v for k, v in case.get("specimen", {}).items() if k in RUN_SPECIMEN_KEYS}
    c["specimen"] = {"source": "file", "path": str(path), **keep}
    return c


def run_cases(client, cases: list[tuple[str, int | None, dict]], out: Path, *, retries: int = 1,
              device: str = "cpu", echo: Callable[[str], None] = print, tag: str = "cases") -> tuple[dict, dict]:
    """Build each distinct specimen once, then run every case, through ``client``.

    Returns:
        (summaries by name, failures by name -> error text).
    """
    from dask.distributed import as_completed

    out = Path(out)
    (out / "specimens").mkdir(parents=True, exist_ok=True)
    spec_futures = {}
    final = []
    for name, row, case in cases:
        spec = case.get("specimen", {})
        if spec.get("source", "synthetic") == "file":
            final.append((name, case, None))
            continue
        key = json.dumps(spec, sort_keys=True)
        if key not in spec_futures:
            import hashlib

            # named by content, so studies and calibrations can share built specimens
            tag_row = f"row{row}_" if row is not None else ""
            path = out / "specimens" / f"specimen_{tag_row}{hashlib.sha1(key.encode()).hexdigest()[:10]}.h5"
            spec_futures[key] = (path, client.submit(build_specimen_task, case, str(path), pure=False,
                                                     retries=retries))
        path, fut = spec_futures[key]
        final.append((name, case_on_file(case, path), fut))
    summaries, failures = {}, {}
    futures = {}
    for name, c, deps in final:
        fut = client.submit(_after, deps, run_case_task, c, str(out / tag / name), device, pure=False,
                            retries=retries)
        futures[fut] = name
    from bonesph.experiment.run import sigterm_as_interrupt

    try:
        with sigterm_as_interrupt():
            for fut in as_completed(list(futures)):
                name = futures[fut]
                try:
                    summaries[name] = fut.result()
                    s = summaries[name]
                    echo(f"  {name}: done ({s['particles']} particles, {s['steps']} steps, {s['wall_s']:.0f} s, "
                         f"peak {s['peak_force_n']:.1f} N)")
                except Exception as exc:  # reported, never silently dropped
                    failures[name] = "".join(traceback.format_exception_only(type(exc), exc)).strip()
                    echo(f"  {name}: FAILED after {retries} retries: {failures[name]}")
    except KeyboardInterrupt:
        # The workers run cases off their main thread and cannot catch the signal. A local
        # cluster of dask_client's is stopped here, then its unfinished cases are marked (a
        # live worker would overwrite the mark); on any other cluster they run on and say
        # so themselves.
        if client in _OWN_CLUSTERS:
            with sigterm_as_interrupt():
                try:
                    cluster = client.cluster
                    client.close()
                    cluster.close()
                except (Exception, KeyboardInterrupt):  # noqa: BLE001 - marking matters more
                    pass
                marked = mark_interrupted(out / tag, [n for n in futures.values() if n not in summaries])
            if marked:
                echo(f"  interrupted: {', '.join(marked)} marked 'interrupted'; re-run the study to resume "
                     "them from their last checkpoints")
        raise
    return summaries, failures


def mark_interrupted(cases_dir: Path, names: list[str]) -> list[str]:
    """Set status 'interrupted' in the run.json of each named case still marked
    'running' (the study was stopped while its workers ran them); returns those names."""
    from bonesph.io.jsonio import write_json

    marked = []
    for name in names:
        path = Path(cases_dir) / name / "run.json"
        try:
            rec = json.loads(path.read_text(encoding="utf-8"))
        except (OSError, ValueError):
            continue  # not started: nothing to mark
        if rec.get("status") == "running":
            rec.update(status="interrupted", note="the study was stopped while this case ran; its last "
                       "checkpoint stands and a re-run of the study resumes it")
            write_json(path, rec)
            marked.append(name)
    return marked


def _after(dep, fn, *args):
    """Run fn(*args) once the dependency (a specimen path) is ready."""
    return fn(*args)


def case_rows(cases, summaries) -> list[tuple[str, int, str, float, float]]:
    """Each complete case's force at every 1 mm after the re-zeroing: (case name,
    specimen row, tip, displacement [mm], force [N])."""
    rows = []
    for name, row, case in cases:
        s = summaries.get(name)
        if s is None or row is None:
            continue
        tip = "sharp" if case["indenter"]["tip"] == "cone" else "flat"
        for p in s["forces_at_mm"]:
            rows.append((name, row, tip, p["displacement_mm"], p["force_n"]))
    return rows


def predicted_rows(cases, summaries) -> list[tuple[int, str, float, float]]:
    """The rows of predicted_forces.csv: force at every 1 mm after the re-zeroing, one
    row per specimen, tip and mm; where several cases share a specimen and tip (seeds,
    or variants of one model) the median over those that reach that mm."""
    groups: dict = {}
    for _, row, tip, d, f in case_rows(cases, summaries):
        groups.setdefault((row, tip, d), []).append(f)
    return [(row, tip, d, float(np.median(fs))) for (row, tip, d), fs in sorted(groups.items())]


def band_rows(cases, summaries) -> list[tuple[int, str, float, float, float, float, int]]:
    """The rows of predicted_bands.csv: per specimen, tip and mm, the 5th percentile,
    median and 95th percentile of the cases' forces (np.percentile, linear between order
    statistics) and how many cases (seeds) reach that mm."""
    groups: dict = {}
    for _, row, tip, d, f in case_rows(cases, summaries):
        groups.setdefault((row, tip, d), []).append(f)
    out = []
    for (row, tip, d), fs in sorted(groups.items()):
        p05, med, p95 = np.percentile(fs, [5, 50, 95])
        out.append((row, tip, d, float(p05), float(med), float(p95), len(fs)))
    return out


def write_bands(path: Path, rows, comment: str) -> None:
    """predicted_bands.csv (specimen, tip, displacement_mm, force_p05_N, force_median_N,
    force_p95_N, seeds)."""
    from bonesph.analysis.agreement import write_commented_csv

    write_commented_csv(path, ["specimen", "tip", "displacement_mm", "force_p05_N", "force_median_N", "force_p95_N",
                               "seeds"],
                        ([int(r), t, f"{d:g}", f"{a:.4g}", f"{m:.4g}", f"{b:.4g}", n] for r, t, d, a, m, b, n in rows),
                        comment)


def case_curves(cases, summaries, cases_dir: Path) -> dict[int, list[tuple[np.ndarray, np.ndarray]]]:
    """{specimen: [(displacement_mm, force_N)]}: each complete case's whole curve,
    displacement counted from its re-zeroing point (the report's bands)."""
    from bonesph.experiment.records import read_force_log

    out: dict = {}
    for name, row, _ in cases:
        s = summaries.get(name)
        log = cases_dir / name / "force_displacement.csv"
        if s is None or row is None or not log.exists():
            continue
        zero = s.get("processed_curve", {}).get("zero_at_displacement_mm")
        if zero is None:
            continue
        t = read_force_log(log)
        d = np.asarray(t["displacement_mm"], float) - float(zero)
        keep = d >= 0
        if keep.sum() > 1:
            out.setdefault(row, []).append((d[keep], np.asarray(t["force_N"], float)[keep]))
    return out


def case_maps(cases, summaries, cases_dir: Path, every_mm: float = 2.0) -> dict[int, dict]:
    """{specimen: {"case": name, "maps": [(depth_mm, png)]}}: the compaction maps of each
    specimen's first complete case nearest every ``every_mm`` of depth (the study compared
    them at 2 mm intervals), for the report."""
    import re

    out: dict = {}
    pat = re.compile(r"compaction_(\d+\.\d+)mm\.png$")
    for name, row, _ in cases:
        if row is None or row in out or name not in summaries:
            continue
        found = []
        for f in sorted((cases_dir / name / "compaction").glob("compaction_*mm.png")):
            m = pat.search(f.name)
            if m:
                found.append((float(m.group(1)), f))
        if not found:
            continue
        depths = np.array([d for d, _ in found])
        picked = []
        for target in np.arange(every_mm, depths.max() + 0.5 * every_mm, every_mm):
            k = int(np.argmin(np.abs(depths - target)))
            if abs(depths[k] - target) <= 0.5 * every_mm and found[k] not in picked:
                picked.append(found[k])
        out[row] = {"case": name, "maps": picked}
    return out


def write_case_forces(path: Path, rows, comment: str) -> None:
    """case_forces.csv: every case's forces (case, specimen, tip, displacement_mm, force_N)."""
    from bonesph.analysis.agreement import write_commented_csv

    write_commented_csv(path, ["case", "specimen", "tip", "displacement_mm", "force_N"],
                        ([name, int(r), t, f"{d:g}", f"{f:.4g}"] for name, r, t, d, f in rows), comment)


def collect_cases(cases: list[tuple[str, int | None, dict]], out: Path, tag: str = "cases") -> tuple[dict, dict]:
    """The summaries of the cases already complete in ``out`` (:func:`case_status`), and
    the others as not run; nothing is run.

    Returns:
        (summaries by name, not-run cases by name -> reason).
    """
    summaries, missing = {}, {}
    for name, _, _ in cases:
        status, summary = case_status(Path(out) / tag / name)
        if summary is not None:
            summaries[name] = summary
        else:
            missing[name] = f"not run (--collect-only; run.json status {status or 'absent'})"
    return summaries, missing


def run_study(data: dict, out: str | Path, *, scheduler: str | None = None, device: str = "cpu",
              echo: Callable[[str], None] = print, client: Any = None, collect_only: bool = False) -> dict:
    """Run the study into ``out``: cases/, specimens/, predicted_forces.csv, the
    statistics report (when measured forces are given) and study_summary.json. With
    ``collect_only`` nothing runs: the outputs are written from the cases already complete
    (a study stopped part-way, its results so far)."""
    from bonesph.analysis.agreement import agreement, bv_tv_from_specimens_csv, read_forces, write_forces
    from bonesph.io.jsonio import write_json

    settings, cases = expand_study(data)
    out = Path(out)
    if collect_only:
        if not (out / "cases").is_dir():
            raise InputError(f"{out} holds no cases/ folder to collect", "give the folder the study ran into (--out)")
        summaries, failures = collect_cases(cases, out)
        echo(f"study {settings['name']}: {len(summaries)} of {len(cases)} cases complete in {out}; nothing run")
        if not summaries:
            raise InputError(f"none of the study's {len(cases)} cases is complete in {out}",
                             "run the study first (without --collect-only)")
    else:
        out.mkdir(parents=True, exist_ok=True)
        own = client is None
        client = client or dask_client(scheduler)
        try:
            echo(f"study {settings['name']}: {len(cases)} cases on {len(client.scheduler_info()['workers'])} "
                 "Dask workers")
            summaries, failures = run_cases(client, cases, out, retries=settings["retries"], device=device,
                                            echo=echo)
        finally:
            if own:
                client.close()
    rows = predicted_rows(cases, summaries)
    write_forces(out / "predicted_forces.csv", rows,
                 comment=f"bonesph study {settings['name']}: force at every 1 mm after the "
                         "re-zeroing where the force first reaches the case's zero_force_n"
                         " (the median over the cases of a specimen where it has several; each in case_forces.csv)")
    write_case_forces(out / "case_forces.csv", case_rows(cases, summaries),
                      comment=f"bonesph study {settings['name']}: each case's force at every 1 mm after the re-zeroing")
    write_bands(out / "predicted_bands.csv", band_rows(cases, summaries),
                comment=f"bonesph study {settings['name']}: the spread of the forces over the cases of each specimen "
                        f"(seeds {', '.join(map(str, settings['seeds']))} of the microstructure where synthetic): "
                        "5th percentile, median, 95th percentile (numpy.percentile, linear)")
    missing = "not run" if collect_only else "failed"
    result = {"name": settings["name"], "cases": {n: {"status": "complete" if n in summaries else missing,
                                                      "error": failures.get(n),
                                                      "peak_force_n": summaries.get(n, {}).get("peak_force_n"),
                                                      "wall_s": summaries.get(n, {}).get("wall_s")}
                                                  for n, _, _ in cases}}
    if settings["measured"] and rows:
        from bonesph.analysis.report import write_report

        m = read_forces(settings["measured"])
        p = read_forces(out / "predicted_forces.csv")
        try:
            stats = agreement(m, p, bv_tv=bv_tv_from_specimens_csv(settings["specimens_csv"]))
            write_report(out / "report", stats, m, p, curves=case_curves(cases, summaries, out / "cases"),
                         maps=case_maps(cases, summaries, out / "cases"))
            result["statistics"] = {k: v for k, v in stats.items() if k != "pairs"}
        except InputError as exc:
            result["statistics"] = {"error": str(exc)}
    write_json(out / "study_summary.json", result)
    if failures and not collect_only:
        echo(f"{len(failures)} case(s) failed: {', '.join(failures)}; re-run the study to retry them")
    return result

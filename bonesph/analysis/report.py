"""The agreement report: the study's plots and one self-contained HTML page."""

from __future__ import annotations

import base64
import html
import os
import shutil
import subprocess
import warnings
from pathlib import Path

import numpy as np

from bonesph.analysis.agreement import ForceTable
from bonesph.io.atomic import atomic_path

__all__ = ["write_report", "curve_band", "screenshot", "BROWSERS"]

#: headless browsers tried for the page's screenshot, in order (the first on the PATH)
BROWSERS = ("chromium", "chromium-browser", "google-chrome", "google-chrome-stable")


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _save(fig, path: Path) -> None:
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=120)


def _points_by_specimen(ax, a, b, spec) -> None:
    for k, s in enumerate(sorted(set(spec))):
        sel = spec == s
        ax.plot(a[sel], b[sel], "o", color=f"C{k}", label=f"specimen {s}")


def _finish(plt, fig, ax, path: Path) -> None:
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    _save(fig, path)
    plt.close(fig)


def _fmt(v, spec: str) -> str:
    return "" if v is None else format(v, spec)


#: displacement grid of the drawn bands [mm]
BAND_STEP_MM = 0.05


def curve_band(curves: list[tuple[np.ndarray, np.ndarray]], step_mm: float = BAND_STEP_MM):
    """(d, p05, median, p95) of several force-displacement curves on a common grid, over
    the displacements every curve reaches (np.percentile, linear between the order
    statistics: with 5 curves p05 lies a fifth of the way from the lowest to the next)."""
    d_hi = min(float(np.max(d)) for d, _ in curves)
    d_lo = max(float(np.min(d)) for d, _ in curves)
    grid = np.arange(np.ceil(max(d_lo, 0.0) / step_mm) * step_mm, d_hi + 1e-12, step_mm)
    forces = np.array([np.interp(grid, d, f) for d, f in curves])
    p05, med, p95 = np.percentile(forces, [5, 50, 95], axis=0)
    return grid, p05, med, p95


def write_report(folder: Path, res: dict, measured: ForceTable, predicted: ForceTable,
                 curves: dict | None = None, maps: dict | None = None) -> Path:
    """scatter.png, bland_altman.png, curves.png, stats.json and report.html in ``folder``.

    Args:
        curves: {specimen: [(displacement_mm, force_N), ...]}: each case's whole
            re-zeroed curve (a study's seeds); curves.png then draws them, their band
            (5th-95th percentile) and median, with the measured points. Without it,
            curves.png joins the 1-mm points.
        maps: {specimen: {"case": name, "maps": [(depth_mm, png path)]}} (a study's
            compaction maps at every 2 mm): shown side by side per specimen."""
    from bonesph.io.jsonio import write_json

    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    plt = _plt()
    x = np.array([p["measured_N"] for p in res["pairs"]])
    y = np.array([p["predicted_N"] for p in res["pairs"]])
    spec = np.array([p["specimen"] for p in res["pairs"]])

    fig, ax = plt.subplots(figsize=(5, 5))
    _points_by_specimen(ax, x, y, spec)
    hi = 1.05 * max(x.max(), y.max())
    ax.plot([0, hi], [0, hi], "k--", lw=0.8, label="identity")
    ax.set(xlim=(0, hi), ylim=(0, hi), xlabel="measured force [N]", ylabel="predicted force [N]", aspect="equal",
           title=f"CCC {res['ccc']:.3f} (95 % CI {res['ccc_ci95'][0]:.3f}-{res['ccc_ci95'][1]:.3f})")
    _finish(plt, fig, ax, folder / "scatter.png")

    fig, ax = plt.subplots(figsize=(6, 4.5))
    mean = 0.5 * (x + y)
    d = y - x
    _points_by_specimen(ax, mean, d, spec)
    ax.axhline(res["ba_bias"], color="k", lw=1, label=f"bias {res['ba_bias']:.1f} N")
    for v in res["ba_loa95"]:
        ax.axhline(v, color="k", lw=0.8, ls="--")
    ax.axhline(0, color="0.6", lw=0.6)
    ax.set(xlabel="mean of measured and predicted [N]", ylabel="predicted - measured [N]",
           title=f"Bland-Altman: limits {res['ba_loa95'][0]:.1f} to {res['ba_loa95'][1]:.1f} N")
    _finish(plt, fig, ax, folder / "bland_altman.png")

    specimens = sorted(set(measured.specimen.tolist()) | set(predicted.specimen.tolist()))
    ncol = min(3, len(specimens))
    nrow = int(np.ceil(len(specimens) / ncol))
    fig, axes = plt.subplots(nrow, ncol, figsize=(4 * ncol, 3.2 * nrow), squeeze=False)
    for ax, s in zip(axes.flat, specimens):
        own = (curves or {}).get(s) or []
        if own:
            for d, f in own:
                ax.plot(d, f, color="C1", lw=0.5, alpha=0.5)
            grid, p05, med, p95 = curve_band(own)
            if len(own) > 1:
                ax.fill_between(grid, p05, p95, color="C1", alpha=0.25, lw=0,
                                label=f"5-95 % over {len(own)} cases")  # seeds, or variants of a study
            ax.plot(grid, med, color="C1", lw=1.8, label="predicted (median)" if len(own) > 1 else "predicted")
        for tab, style, label in ((measured, "o-", "measured"), (predicted, "s--", "predicted")):
            if own and tab is predicted:
                continue
            sel = tab.specimen == s
            order = np.argsort(tab.displacement_mm[sel])
            if sel.any():
                ax.plot(tab.displacement_mm[sel][order], tab.force_n[sel][order], "ko" if own else style, ms=3,
                        label=label)
        ax.set(title=f"specimen {s}", xlabel="displacement [mm]", ylabel="force [N]")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
    for ax in list(axes.flat)[len(specimens):]:
        ax.axis("off")
    fig.tight_layout()
    _save(fig, folder / "curves.png")
    plt.close(fig)

    write_json(folder / "stats.json", res)
    rows = [("matched pairs n", f"{res['n']}"),
            ("Lin's CCC (95 % CI)", f"{res['ccc']:.4f} ({res['ccc_ci95'][0]:.4f} - {res['ccc_ci95'][1]:.4f})"),
            ("Pearson r", f"{res['pearson_r']:.4f}"), ("bias correction C_b", f"{res['c_b']:.4f}"),
            ("Bland-Altman bias (95 % CI) [N]",
             f"{res['ba_bias']:.2f} ({res['ba_bias_ci95'][0]:.2f} - {res['ba_bias_ci95'][1]:.2f})"),
            ("limits of agreement [N]", f"{res['ba_loa95'][0]:.2f} to {res['ba_loa95'][1]:.2f}"),
            ("coefficient of repeatability [N]", f"{res['cr']:.2f}"),
            ("mean absolute percentage error", f"{res['mape_percent']:.1f} %")]
    table = "".join(f"<tr><td>{html.escape(a)}</td><td>{html.escape(b)}</td></tr>" for a, b in rows)
    sp = "".join(f"<tr><td>{e['displacement_mm']:g}</td><td>{e['n']}</td><td>{_fmt(e['rho'], '.3f')}</td>"
                 f"<td>{_fmt(e['p'], '.3g')}</td></tr>" for e in res["spearman_by_mm"])
    if not sp:
        sp = ('<tr><td colspan="4">not computed: no BV/TV of the specimens (bonesph stats --specimens '
              'specimens.csv)</td></tr>')
    imgs = "".join(f'<figure><img src="data:image/png;base64,{base64.b64encode((folder / n).read_bytes()).decode()}"'
                   f' alt="{n}"><figcaption>{c}</figcaption></figure>'
                   for n, c in (("scatter.png", "measured vs predicted, identity line"),
                                ("bland_altman.png", "Bland-Altman: difference vs mean, bias and 95 % limits"),
                                ("curves.png", "force-displacement per specimen")))
    def png(path: Path) -> str:
        return base64.b64encode(Path(path).read_bytes()).decode()

    rows_maps = []
    for s in sorted(maps or {}):
        entry = maps[s]
        cells = "".join(f'<figure class="map"><img src="data:image/png;base64,{png(f)}" alt="depth {d:g} mm">'
                        f"<figcaption>{d:.2f} mm past contact</figcaption></figure>" for d, f in entry["maps"])
        if cells:
            rows_maps.append(f"<h3>specimen {s} <small>({html.escape(entry['case'])})</small></h3>"
                             f'<div class="maps">{cells}</div>')
    maps_html = ("<h2>Compaction: density change on the coronal slice through the implant axis, every 2 mm</h2>"
                 + "".join(rows_maps)) if rows_maps else ""
    page = f"""<!doctype html><html><head><meta charset="utf-8"><title>bonesph agreement report</title>
<style>body{{font-family:sans-serif;max-width:72em;margin:2em auto}}table{{border-collapse:collapse}}
td,th{{border:1px solid #bbb;padding:.25em .6em}}img{{max-width:100%}}
.maps{{display:flex;flex-wrap:wrap;gap:.3em}}figure.map{{margin:0;flex:0 0 32%}}
figure.map figcaption{{text-align:center;font-size:.85em}}</style></head><body>
<h1>Agreement of predicted with measured forces</h1>
<p>measured: {html.escape(measured.source)}<br>predicted: {html.escape(predicted.source)}<br>
Differences are predicted - measured. Statistics: Lin 1989/2000 (CCC, z-transform CI), Steichen &amp; Cox 2002
(C_b), Bland &amp; Altman 1986/1999 (limits of agreement and their CIs; CR = 1.96 s_d).</p>
<table>{table}</table>
<h2>Spearman's rho of the pooled forces against BV/TV, per displacement</h2>
<table><tr><th>displacement [mm]</th><th>n</th><th>rho</th><th>p (two-tailed)</th></tr>{sp}</table>
{imgs}
{maps_html}</body></html>"""
    with atomic_path(folder / "report.html") as tmp:
        tmp.write_text(page, encoding="utf-8")
    shot = screenshot(folder / "report.html", folder / "report.png",
                      height=_page_height(len(curves or {}), [len(m["maps"]) for m in (maps or {}).values()]))
    if shot is None:  # no browser: a screenshot of an earlier page would mislead
        (folder / "report.png").unlink(missing_ok=True)
    return folder / "report.html"


def _page_height(n_curves: int, maps_per_specimen: list[int]) -> int:
    """A window tall enough for the whole page [px] (headless screenshots take the window,
    not the page): tables and two plots, the curves' grid, and per specimen its maps,
    three to a row of about 720 px at the page's 72 em (measured in Chromium 150)."""
    map_rows = sum((n + 2) // 3 for n in maps_per_specimen)
    return 2300 + 320 * max((n_curves + 2) // 3, 2) + 720 * map_rows + 60 * len(maps_per_specimen)


def screenshot(page: Path, png: Path, width: int = 1400, height: int = 3000, timeout_s: float = 120.0) -> Path | None:
    """The page as a browser draws it: ``png`` from the first headless browser of
    :data:`BROWSERS` on the PATH (none: nothing written, None returned). A reviewer sees
    what the report looks like without opening it, and the check that the page renders is
    a real browser's. ``BONESPH_NO_SCREENSHOT=1`` turns it off. A browser that fails or
    hangs leaves a warning, never a failed report (the page itself is written first)."""
    if os.environ.get("BONESPH_NO_SCREENSHOT"):
        return None
    exe = next(filter(None, map(shutil.which, BROWSERS)), None)
    if exe is None:
        return None
    png = Path(png)
    tmp = png.with_name(f".{png.stem}.part.png")  # renamed onto png only when it is a PNG
    cmd = [exe, "--headless", "--no-sandbox", "--disable-gpu", "--hide-scrollbars",
           f"--window-size={int(width)},{int(height)}", f"--screenshot={tmp}", Path(page).resolve().as_uri()]
    try:
        subprocess.run(cmd, capture_output=True, timeout=timeout_s, check=False)
    except (OSError, subprocess.TimeoutExpired) as e:
        tmp.unlink(missing_ok=True)
        warnings.warn(f"no screenshot of {page}: {exe} failed ({e})", stacklevel=2)
        return None
    if not (tmp.is_file() and tmp.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"):
        tmp.unlink(missing_ok=True)
        warnings.warn(f"no screenshot of {page}: {exe} wrote no PNG", stacklevel=2)
        return None
    os.replace(tmp, png)
    return png

"""Agreement statistics against hand-worked values and independent implementations."""

from __future__ import annotations

import json
import math
import shutil

import numpy as np
import pytest
from scipy import stats

from bonesph.analysis.agreement import ForceTable, agreement, bland_altman, lin_ccc, read_forces, write_forces
from bonesph.errors import InputError


def _table(rows, source=""):
    s, t, d, f = zip(*rows)
    return ForceTable(np.array(s), np.array(t, object), np.array(d, float), np.array(f, float), source)


def test_hand_worked_ccc_cb_bland_altman():
    """x = 1..5, y = 1.5, 2, 3.5, 3.5, 5.5, worked by hand:
    xbar 3, ybar 3.2, s_x^2 2, s_y^2 1.96, s_xy 1.9 (1/n moments);
    rho_c = 2 (1.9) / (2 + 1.96 + 0.2^2) = 0.95; r = 1.9 / sqrt(3.92) = 0.959645;
    C_b = 0.95 / r = 0.989949; d = y - x = 0.5, 0, 0.5, -0.5, 0.5: bias 0.2,
    s_d = sqrt(0.8 / 4) = 0.447214, limits 0.2 -+ 1.96 s_d = -0.676523, 1.076523;
    CR = 1.96 s_d = 0.876523; MAPE = (0.5 + 0 + 1/6 + 0.125 + 0.1) / 5 = 17.8333 %."""
    x = np.array([1.0, 2, 3, 4, 5])
    y = np.array([1.5, 2.0, 3.5, 3.5, 5.5])
    c = lin_ccc(x, y)
    assert c["ccc"] == pytest.approx(0.95, abs=1e-12)
    assert c["pearson_r"] == pytest.approx(0.959645, abs=1e-6)
    assert c["c_b"] == pytest.approx(0.989949, abs=1e-6)
    assert c["ccc"] == pytest.approx(c["pearson_r"] * c["c_b"], rel=1e-12)
    b = bland_altman(x, y)
    assert b["ba_bias"] == pytest.approx(0.2, abs=1e-12)
    assert b["ba_sd"] == pytest.approx(math.sqrt(0.2), abs=1e-12)
    np.testing.assert_allclose(b["ba_loa95"], [-0.676523, 1.076523], atol=1e-6)
    assert b["cr"] == pytest.approx(0.876523, abs=1e-6)
    # the bias CI: 0.2 -+ t(4, 0.975) s_d / sqrt(5), t = 2.776445
    np.testing.assert_allclose(b["ba_bias_ci95"], [0.2 - 2.776445 * 0.2, 0.2 + 2.776445 * 0.2], atol=1e-5)
    m = _table([(1, "flat", k + 1, v) for k, v in enumerate(x)])
    p = _table([(1, "flat", k + 1, v) for k, v in enumerate(y)])
    res = agreement(m, p)
    assert res["mape_percent"] == pytest.approx(17.8333, abs=1e-3)
    assert res["n"] == 5


def test_ccc_ci_reduces_to_fisher_z_without_location_or_scale_shift():
    """With equal means and variances (u = 0, v = 1) rho_c = r and Lin's variance of
    z = atanh(rho_c) reduces to 1 / (n - 2)."""
    rng = np.random.default_rng(0)
    a = rng.standard_normal(40)
    b = 0.8 * a + 0.6 * rng.standard_normal(40)
    # standardise both: same mean and (1/n) variance
    x = (a - a.mean()) / a.std()
    y = (b - b.mean()) / b.std()
    c = lin_ccc(x, y)
    r = stats.pearsonr(x, y).statistic
    assert c["ccc"] == pytest.approx(r, rel=1e-12)
    half = 1.959963984540054 / math.sqrt(40 - 2)
    np.testing.assert_allclose(c["ccc_ci95"], [math.tanh(math.atanh(r) - half), math.tanh(math.atanh(r) + half)],
                               rtol=1e-10)


def test_pearson_and_spearman_match_scipy():
    rng = np.random.default_rng(4)
    bv = {1: 0.18, 2: 0.19, 3: 0.20, 4: 0.27, 5: 0.28, 6: 0.30}
    rows_m, rows_p = [], []
    for s, f in bv.items():
        for d in (1.0, 2.0, 3.0):
            rows_m.append((s, "flat", d, 100 * f * d + rng.normal(0, 3)))
            if s in (1, 4, 5):  # predictions for only some specimens, and one extra
                rows_p.append((s, "flat", d, 110 * f * d + rng.normal(0, 3)))
    rows_p.append((6, "flat", 4.0, 150.0))
    m, p = _table(rows_m), _table(rows_p)
    res = agreement(m, p, bv_tv=bv)
    x = np.array([r[3] for r in rows_m if r[0] in (1, 4, 5)])
    y = np.array([r[3] for r in rows_p if r[2] <= 3])
    assert res["n"] == 9
    assert res["pearson_r"] == pytest.approx(stats.pearsonr(x, y).statistic, rel=1e-12)
    at2 = next(e for e in res["spearman_by_mm"] if e["displacement_mm"] == 2.0)
    f2 = [r[3] for r in rows_m if r[2] == 2.0] + [r[3] for r in rows_p if r[2] == 2.0]
    b2 = [bv[r[0]] for r in rows_m if r[2] == 2.0] + [bv[r[0]] for r in rows_p if r[2] == 2.0]
    ref = stats.spearmanr(b2, f2)
    assert at2["n"] == 9
    assert at2["rho"] == pytest.approx(ref.statistic) and at2["p"] == pytest.approx(ref.pvalue)
    assert next(e for e in res["spearman_by_mm"] if e["displacement_mm"] == 4.0)["n"] == 1


def test_force_files_round_trip_and_bad_files(tmp_path):
    path = tmp_path / "f.csv"
    write_forces(path, [(1, "flat", 1.0, 58.3), (1, "flat", 2.0, 57.1)], comment="test")
    t = read_forces(path)
    assert list(t.force_n) == [58.3, 57.1] and list(t.specimen) == [1, 1]
    with pytest.raises(InputError, match="does not exist"):
        read_forces(tmp_path / "none.csv")
    (tmp_path / "bad.csv").write_text("a,b\n1,2\n")
    with pytest.raises(InputError, match="expected the columns"):
        read_forces(tmp_path / "bad.csv")
    (tmp_path / "dup.csv").write_text("specimen,tip,displacement_mm,force_N\n1,flat,1,2\n1,flat,1,3\n")
    with pytest.raises(InputError, match="two rows"):
        read_forces(tmp_path / "dup.csv")
    other = tmp_path / "other.csv"
    write_forces(other, [(9, "flat", 1.0, 1.0)])
    with pytest.raises(InputError, match="matches"):
        agreement(read_forces(path), read_forces(other))


def test_stats_cli_json_and_report(tmp_path, shared_data):
    """`bonesph stats` on the calibration forces against a perturbed copy: the JSON keys of
    the issue, and a report folder with the plots and the HTML."""
    from typer.testing import CliRunner

    from bonesph.cli import app

    meas = read_forces(shared_data / "calibration_forces.csv")
    pred = tmp_path / "pred.csv"
    write_forces(pred, [(int(s), t, float(d), float(f) * 1.1 + 2.0)
                        for s, t, d, f in zip(meas.specimen, meas.tip, meas.displacement_mm, meas.force_n)])
    res = CliRunner().invoke(app, ["stats", str(shared_data / "calibration_forces.csv"), str(pred), "--json",
                                   "--specimens", str(shared_data / "specimens.csv"), "--report",
                                   str(tmp_path / "rep")])
    assert res.exit_code == 0, res.output
    out = json.loads(res.stdout)
    for key in ("n", "ccc", "ccc_ci95", "pearson_r", "c_b", "ba_bias", "ba_loa95", "cr", "mape_percent",
                "spearman_by_mm"):
        assert key in out
    assert out["n"] == len(meas)
    assert out["pearson_r"] == pytest.approx(1.0)  # an exact linear map
    assert 0 < out["c_b"] < 1
    for name in ("scatter.png", "bland_altman.png", "curves.png", "report.html", "stats.json"):
        assert (tmp_path / "rep" / name).is_file()


def _report_inputs(shared_data):
    from bonesph.analysis.agreement import agreement

    meas = read_forces(shared_data / "calibration_forces.csv")
    pred = ForceTable(meas.specimen, meas.tip, meas.displacement_mm, meas.force_n * 1.1, "pred")
    return agreement(meas, pred), meas, pred


def _fake_browser(folder, body):
    folder.mkdir()
    exe = folder / "chromium"
    exe.write_text("#!/bin/sh\n" + body)
    exe.chmod(0o755)
    return folder


def test_report_screenshot_comes_from_the_browser_on_the_path(tmp_path, shared_data, monkeypatch):
    """The page's screenshot is the headless browser's PNG (here a stand-in that copies a
    PNG to where --screenshot= says, so the call's arguments are what is checked); a
    browser that writes nothing leaves a warning, the page, and no stale report.png."""
    from bonesph.analysis.report import write_report

    src = tmp_path / "src.png"
    src.write_bytes(b"\x89PNG\r\n\x1a\n" + bytes(range(32)))
    good = _fake_browser(tmp_path / "good", 'for a in "$@"; do case "$a" in --screenshot=*) '
                         f'/bin/cp "{src}" "${{a#--screenshot=}}";; esac; done\n')
    bad = _fake_browser(tmp_path / "bad", "exit 1\n")
    monkeypatch.delenv("BONESPH_NO_SCREENSHOT", raising=False)
    res, meas, pred = _report_inputs(shared_data)
    monkeypatch.setenv("PATH", str(good))
    page = write_report(tmp_path / "rep", res, meas, pred)
    shot = tmp_path / "rep" / "report.png"
    assert page.is_file() and shot.read_bytes() == src.read_bytes()
    monkeypatch.setenv("PATH", str(bad))
    with pytest.warns(UserWarning, match="wrote no PNG"):
        write_report(tmp_path / "rep", res, meas, pred)
    assert (tmp_path / "rep" / "report.html").is_file() and not shot.exists()
    assert not list((tmp_path / "rep").glob(".report*"))


@pytest.mark.skipif(not shutil.which("chromium"), reason="no chromium on the PATH")
def test_report_screenshot_in_a_real_browser(tmp_path, shared_data, monkeypatch):
    """Chromium draws the page: a PNG of the window's size, not blank (the plots put
    thousands of distinct colours on it)."""
    import matplotlib.pyplot as plt

    from bonesph.analysis.report import write_report

    monkeypatch.delenv("BONESPH_NO_SCREENSHOT", raising=False)
    res, meas, pred = _report_inputs(shared_data)
    write_report(tmp_path / "rep", res, meas, pred)
    img = plt.imread(tmp_path / "rep" / "report.png")
    assert img.shape[1] == 1400 and img.shape[0] >= 2200
    assert len(np.unique(img[..., :3].reshape(-1, 3), axis=0)) > 1000

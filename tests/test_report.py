"""The validation report: zoom window, plot files, the self-contained HTML page."""

from __future__ import annotations

import base64
import re

import numpy as np
import pytest
import yaml

from driveline_id import api
from driveline_id.report import html_page, plot_files, render_figures, write_plots, zoom_window


def test_zoom_window_finds_the_oscillation_not_the_ramp():
    t = np.arange(0.0, 60.0, 0.01)
    y = 2.0 * t                                             # a slow ramp everywhere
    burst = (t >= 40.0) & (t < 44.0)
    y[burst] += np.sin(2 * np.pi * 2.0 * t[burst])          # an oscillation at 40-44 s
    lo, hi = zoom_window(t, y, 4.0)
    assert hi - lo == pytest.approx(4.0, abs=0.02)
    assert 38.0 <= lo <= 41.0 and 43.0 <= hi <= 46.0
    assert zoom_window(t[:100], y[:100], 4.0) == (0.0, pytest.approx(0.99))


@pytest.fixture(scope="module")
def checked(simulated_log, tmp_path_factory):
    """A simulated log's truth validated on it (the tests pass) and with the drive-shaft
    stiffness halved (they fail), and their figures."""
    log, truth = simulated_log("report", model="model1", gear=5, duration=30.0, seed=12)
    folder = tmp_path_factory.mktemp("report")
    right, wrong = folder / "truth.yaml", folder / "half_k.yaml"
    right.write_text(yaml.safe_dump(truth), encoding="utf-8")
    k = truth["parameters"]["k"]
    k["value"] = 0.5 * float(k["value"])
    k.pop("value_full", None)
    wrong.write_text(yaml.safe_dump(truth), encoding="utf-8")
    check = api.validate([str(right), str(wrong)], log)
    return check, render_figures(check.result)


def test_html_page_embeds_every_figure_and_marks_the_verdicts(checked):
    checked, figures = checked
    page = html_page(checked.result, figures)
    images = re.findall(r"<img alt='[^']*' src='data:image/png;base64,([^']+)'", page)
    assert len(images) == len(figures) >= 11                # 5 per model and the comparison
    assert all(base64.b64decode(b).startswith(b"\x89PNG") for b in images)
    verdicts = checked.verdicts
    # every verdict in its cell; the halved stiffness fails most tests
    for v in ("pass", "fail"):
        assert page.count(f"<td class='{v}'>{v}</td>") == int((verdicts == v).sum().sum())
    assert int((verdicts.loc["half_k"] == "fail").sum().sum()) >= 4


def test_write_plots_replaces_an_earlier_runs_plots_only(checked, tmp_path):
    checked, figures = checked
    (tmp_path / "old_residuals.png").write_bytes(b"old")
    (tmp_path / "notes.png").write_bytes(b"mine")
    written = write_plots(tmp_path, figures)
    names = sorted(p.name for p in tmp_path.iterdir())
    assert names == sorted([*figures, "notes.png"])
    assert sorted(written) == sorted(str(tmp_path / n) for n in figures)
    per, comparison = plot_files(checked.result, tmp_path)
    assert set(per) == {mv.label for mv in checked.result.models}
    listed = [p for d in per.values() for p in d.values()] + list(comparison.values())
    assert all((tmp_path / p.split("/")[-1]).is_file() for p in listed)

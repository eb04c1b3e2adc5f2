"""Plots from a fixed set of rows: the files exist and hold the expected series."""

import re

from reports import plots
from reports.tables import layout


def test_line_plot_series_and_bands(demos_rows, tmp_path):
    fig = plots.line_plot(demos_rows, layout(demos_rows))
    ax = fig.axes[0]
    lines = {ln.get_label(): ln for ln in ax.get_lines()}
    assert set(lines) == {"C3DM", "Diffusion Policy"}
    assert list(lines["C3DM"].get_xdata()) == [5, 10, 30]
    assert list(lines["C3DM"].get_ydata()) == [30.0, 60.0, 90.0]
    assert ax.get_xlabel() == "demos" and len(ax.collections) == 2  # one band each
    png, svg = plots.save(fig, tmp_path / "line")
    assert png.stat().st_size > 1000 and png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    text = svg.read_text()
    assert 'id="series-0"' in text and 'id="series-1"' in text and 'id="band-0"' in text
    assert "C3DM" in text and "Diffusion Policy" in text
    assert plots.svg_text(fig).startswith("<svg") and "<!DOCTYPE" not in plots.svg_text(fig)


def test_grouped_bars(drift_rows, tmp_path):
    lay = layout(drift_rows, {"rows": ["method", "constrain"], "columns": "drift"})
    fig = plots.bar_plot(drift_rows, lay)
    ax = fig.axes[0]
    labels = [t.get_text() for t in ax.get_legend().get_texts()]
    assert labels == ["C3DM", "C3DM-Mask"]
    assert [t.get_text() for t in ax.get_xticklabels()] == ["no drift", "drift"]
    heights = sorted(round(p.get_height(), 6) for p in ax.patches)
    assert heights == [40.0, 45.0, 60.0, 80.0]
    _, svg = plots.save(fig, tmp_path / "bars")
    assert len(re.findall(r'id="series-\d-bar-\d"', svg.read_text())) == 4


def test_report_figures_and_strips(demos_rows, drift_rows):
    assert [k for k, _ in plots.report_figures(demos_rows)] == ["line"]
    assert [k for k, _ in plots.report_figures(drift_rows)] == ["bars"]
    assert plots.fixation_strips(drift_rows) is None  # no images in these rows
    png = plots.png_bytes(plots.report_figures(drift_rows)[0][1])
    rows = [{**drift_rows[0], "fixation_png": png}, {**drift_rows[1], "fixation_png": png}]
    fig = plots.fixation_strips(rows, [rows[1]["run_id"]])
    assert len(fig.axes) == 1 and rows[1]["run_id"] in fig.axes[0].get_title()


def test_the_report_strips_show_the_first_run_of_each_cell(drift_rows):
    """A study over several cells gets one fixation strip per cell (the first finished run
    with an image), not the first few runs, which may all be one cell's seeds."""
    png = plots.png_bytes(plots.report_figures(drift_rows)[0][1])
    rows = [{**r, "fixation_png": png} for r in drift_rows]
    lay = layout(rows, {"rows": ["method", "constrain"], "columns": "drift"})
    cells = {(r["spec"].get("constrain"), r["spec"].get("drift")) for r in rows}
    chosen = plots.strip_runs(rows, lay)
    assert len(chosen) == len(cells) == 4
    assert {(r["spec"].get("constrain"), r["spec"].get("drift")) for r in chosen} == cells
    fig = plots.fixation_strips(rows, lay=lay)
    assert [ax.get_title().split(":")[0] for ax in fig.axes] == [r["run_id"] for r in chosen]
    assert plots.strip_runs(rows, lay, limit=2) == chosen[:2]

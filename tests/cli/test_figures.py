"""Issue 14: every figure has one panel per quantity drawn (no empty row), axes labelled with units,
variants told apart in every panel, both wheels' torques, and lines drawn at screen resolution.
Issue 35 item 6: the start-up in a panel of its own, the steady window per variant at its own scale, no
empty panel (SMC has no network), no offset notation, words and units on every axis, and a caption that
names the disturbance and every override."""
import matplotlib.colors as mc
import numpy as np
import pytest

from asmc_cosim.orchestrator.analysis import plots
from asmc_cosim.orchestrator.sweep import report

TRACKING = {"x": "plant.x", "y": "plant.y", "theta": "plant.theta", "x_r": "reference.x_r", "y_r": "reference.y_r",
            "theta_r": "reference.theta_r", "tau_l": "controller.tau_l", "tau_r": "controller.tau_r",
            "steady_start": 10.0}
UNITLESS = ("V = ",)  # V mixes units (S.S/2 + weight terms): its label says so


def _run(seed: int, diagnostics: bool = True):
    time = np.linspace(0.0, 20.0, 20001)
    rng = np.random.default_rng(seed)
    signals = {"plant.x": np.cos(time), "plant.y": np.sin(time), "plant.theta": time,
               "reference.x_r": np.cos(time) + 0.01, "reference.y_r": np.sin(time), "reference.theta_r": time + 0.01,
               "controller.tau_l": 50 * np.exp(-time) + rng.normal(0, 0.1, len(time)),
               "controller.tau_r": 60 * np.exp(-time) + rng.normal(0, 0.1, len(time))}
    if diagnostics:
        for name, _ in plots.DIAGNOSTICS:
            signals[name] = rng.normal(size=len(time))
    return time, signals


@pytest.fixture
def figures(monkeypatch):
    """The matplotlib figures the functions draw (saving skipped)."""
    drawn = []
    monkeypatch.setattr(plots, "save_figure", lambda fig, stem, formats=("png",): drawn.append(fig) or [])
    monkeypatch.setattr(report, "save_figure", lambda fig, stem, formats=("png",): drawn.append(fig) or [])
    return drawn


def _labelled_with_units(ax) -> bool:
    y = ax.get_ylabel()
    return bool(ax.get_xlabel()) and bool(y) and ("[" in y or y.startswith(UNITLESS))


@pytest.mark.parametrize("diagnostics, panels", [(True, 10), (False, 5)])
def test_a_run_figure_has_one_labelled_panel_per_quantity_and_no_empty_row(figures, tmp_path, diagnostics, panels):
    time, signals = _run(1, diagnostics)
    plots.run_figures(time, signals, TRACKING, tmp_path / "figure")
    fig, = figures
    assert len(fig.axes) == panels and all(ax.lines for ax in fig.axes)
    assert all(_labelled_with_units(ax) for ax in fig.axes), [ax.get_ylabel() for ax in fig.axes]
    rows = {round(ax.get_position().y0, 3) for ax in fig.axes}
    assert len(rows) == -(-panels // 3)  # every row holds a panel


def test_a_run_figure_leaves_out_what_is_zero_throughout_and_says_so(figures, tmp_path):
    """SMC has no network: its weight norms are zero throughout; no empty panels, the caption says why."""
    time, signals = _run(1)
    signals["controller.W_norm1"] = np.zeros_like(time)
    signals["controller.W_norm2"] = np.zeros_like(time)
    plots.run_figures(time, signals, TRACKING, tmp_path / "figure", caption="scenario s")
    fig, = figures
    assert len(fig.axes) == 8 and not any("weight norm" in ax.get_ylabel() for ax in fig.axes)
    assert any("not drawn, zero throughout: W_norm1, W_norm2" in t.get_text() for t in fig.texts)


def test_the_run_figure_draws_the_torques_start_up_apart_and_the_sliding_variables_against_the_layer(
        figures, tmp_path):
    time, signals = _run(1)
    plots.run_figures(time, signals, TRACKING, tmp_path / "figure", boundary_layers=(0.05, 0.1))
    fig, = figures
    start, after = fig.axes[3], fig.axes[4]
    assert "start-up [0, 2] s" in start.get_title() and "after 2 s" in after.get_title()
    assert after.get_ylim()[1] < 10.0 < 50.0 < start.get_ylim()[1]  # the start-up peak (60 N m) is not the later scale
    s1 = next(ax for ax in fig.axes if ax.get_ylabel().startswith("sliding variable S1"))
    assert s1.get_yscale() == "symlog" and s1.patches  # the band ±phi_b
    assert "boundary layer" in s1.get_legend().get_texts()[0].get_text()


def test_the_comparison_shows_both_wheels_tells_coinciding_variants_apart_and_zooms_on_the_steady_window(
        figures, tmp_path):
    runs = {"smc": _run(1), "asmc": _run(2), "asmc-literal": _run(1)}  # asmc-literal coincides with smc
    plots.comparison_figure(runs, TRACKING, tmp_path / "comparison", caption="disturbance: tau_d_const_l = 0.5")
    fig, = figures
    # 6 whole-run panels, 3 + 3 steady panels (one per variant, each at its own scale), and the table
    assert len(fig.axes) == 6 + 2 * 3 + 1
    drawn = [ax for ax in fig.axes if ax.lines]
    assert len(drawn) == 12 and all(_labelled_with_units(ax) for ax in drawn[:6])
    titles = [ax.get_title() for ax in fig.axes]
    assert "left wheel torque after 2 s" in titles and "right wheel torque after 2 s" in titles
    error = fig.axes[1]
    assert error.get_yscale() == "log" and fig.axes[2].get_yscale() == "log"
    styles = {(line.get_color(), line.get_linestyle()) for line in error.lines}
    assert len(styles) == 3  # three variants, three colour-and-style pairs
    assert "asmc-literal (on smc's line: within 1%)" in [t.get_text() for t in error.get_legend().get_texts()]
    steady_errors = fig.axes[6:9]
    assert "steady window [10, 20] s" in steady_errors[0].get_title()
    for ax in steady_errors + fig.axes[9:12]:
        low, high = ax.get_ylim()
        assert high - low < 5.0  # each variant at the steady scale (noise of 0.1 N m), not the 60 N m start-up
    table = fig.axes[12]
    assert table.tables and "steady RMS" in table.tables[0].get_celld()[(0, 1)].get_text().get_text()
    assert any("disturbance: tau_d_const_l = 0.5" in t.get_text() for t in fig.texts)


def test_no_axis_uses_offset_notation(figures, tmp_path):
    """A signal settling at 113.1 with a ripple of 1e-4 would read "+1.131e2" over the axis; here the
    ticks say the values themselves."""
    time, signals = _run(1)
    signals["controller.tau_l"] = 113.1 + 1e-4 * np.sin(time)
    signals["controller.tau_r"] = 113.1 + 1e-4 * np.cos(time)
    plots.run_figures(time, signals, TRACKING, tmp_path / "figure")
    plots.comparison_figure({"smc": (time, signals)}, TRACKING, tmp_path / "comparison")
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    for fig in figures:
        FigureCanvasAgg(fig).draw()
        for ax in fig.axes:
            for axis in (ax.xaxis, ax.yaxis):
                assert not axis.get_offset_text().get_text().startswith(("+", "-")), (ax.get_ylabel(),
                                                                                     axis.get_offset_text())


def test_screen_resolution_keeps_every_extreme_and_few_points():
    time = np.linspace(0.0, 20.0, 200001)
    values = np.sin(time)
    values[123457] = 40.0  # a spike of one sample
    values[99] = -7.0
    t, v = plots.screen(time, values)
    assert len(t) <= 2 * plots.SCREEN_POINTS + 1 and np.all(np.diff(t) > 0)
    assert v.max() == 40.0 and v.min() == -7.0 and t[-1] == 20.0


def test_sweep_histograms_share_bins_keep_each_variants_colour_and_never_have_zero_width(figures, tmp_path,
                                                                                       monkeypatch):
    class Sweep:
        name, variants, metrics = "s", ["smc", "asmc"], ["rms_position_error_steady_m", "final_position_error_m"]
        converged_metric, converged_below, columns = "rms_position_error_steady_m", 0.25, []
        scenario, targets = None, []

    rows = [{"case": k, "variant": v, "status": "completed", "converged": True,
             "rms_position_error_steady_m": 0.3 if v == "smc" else 0.05 + 0.01 * k,
             "final_position_error_m": float("nan") if v == "smc" else 0.1 + 0.01 * k}
            for k in range(10) for v in ("smc", "asmc")]
    monkeypatch.setattr(report, "markdown_report", lambda sweep, rows, partial="": "")
    report.write_report(Sweep, rows, tmp_path)
    hist = figures[1]
    first, second = hist.axes
    assert all(ax.get_xlabel() and ax.get_ylabel() == "runs" for ax in hist.axes)
    assert first.get_xlabel() == "steady RMS position error [m]"  # words and unit, not the metric's key
    smc_bars = [p for p in first.patches if p.get_facecolor()[:3] == first.patches[0].get_facecolor()[:3]]
    assert all(p.get_width() > 0 for p in first.patches) and smc_bars
    colours = {tuple(round(c, 3) for c in p.get_facecolor()[:3]) for p in second.patches}
    assert colours == {tuple(round(c, 3) for c in mc.to_rgb("C1"))}  # asmc alone keeps asmc's colour


def _overlaps(a, b) -> bool:
    return a.x0 < b.x1 and b.x0 < a.x1 and a.y0 < b.y1 and b.y0 < a.y1


@pytest.mark.parametrize("kind", ["run, 9 panels", "run, 4 panels", "run, small ripple on an offset", "comparison"])
def test_the_fixed_margins_keep_every_label_inside_the_figure_and_off_the_other_panels(figures, tmp_path, kind):
    """The margins are set in inches (grid_layout), not measured: check what tight_layout would ensure,
    with wide tick labels (values of order -1e-4, -5e4 and -1e7, a ripple of 1e-5 on -1e-3) and the titles."""
    if kind == "comparison":
        plots.comparison_figure({"smc": _run(1), "asmc": _run(2)}, TRACKING, tmp_path / "c", title="a title")
    else:
        time, signals = _run(1, diagnostics=kind != "run, 4 panels")
        signals["controller.tau_l"] = -1e3 * signals["controller.tau_l"]
        signals["plant.x"] = -1e7 * signals["plant.x"]
        for name, _ in plots.DIAGNOSTICS:
            if name in signals:
                signals[name] = (-1e-3 - 1e-5 * np.sin(time) if kind == "run, small ripple on an offset" else
                                 -1e-4 * abs(signals[name]) - 1e-3)
        plots.run_figures(time, signals, TRACKING, tmp_path / "f", title="a title")
    fig, = figures
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    renderer = FigureCanvasAgg(fig).get_renderer()  # the figure was closed: a canvas to measure on
    boxes = [ax.get_tightbbox(renderer) for ax in fig.axes]  # the panel with its ticks, labels and title
    frame = fig.bbox
    for box in boxes:
        assert frame.x0 <= box.x0 and box.x1 <= frame.x1 and frame.y0 <= box.y0 and box.y1 <= frame.y1, box
    for i, a in enumerate(boxes):
        for b in boxes[i + 1:]:
            assert not _overlaps(a, b), (a, b)

"""Issue 35 item 5: a run's figure is drawn in a process started as the run starts (matplotlib's import on
another core while the run simulates).  The figure is the one this process would draw, byte for byte; an
error there is raised here as it would have been; a process that dies costs nothing but the head start."""
import os
import signal

import numpy as np
import pytest

from asmc_cosim.orchestrator.analysis import plots
from asmc_cosim.orchestrator.analysis.figure_process import IN_PROCESS_ENV, FigureProcess, worth_a_process

TRACKING = {"x": "plant.x", "y": "plant.y", "theta": "plant.theta", "x_r": "reference.x_r", "y_r": "reference.y_r",
            "theta_r": "reference.theta_r", "tau_l": "controller.tau_l", "tau_r": "controller.tau_r",
            "steady_start": 1.0}


def _signals():
    time = np.linspace(0.0, 2.0, 2001)
    return time, {"plant.x": np.cos(time), "plant.y": np.sin(time), "plant.theta": time,
                  "reference.x_r": np.cos(time) + 0.01, "reference.y_r": np.sin(time), "reference.theta_r": time + 0.01,
                  "controller.tau_l": 5 * np.exp(-time), "controller.tau_r": 6 * np.exp(-time)}


def test_the_figure_drawn_there_is_the_one_drawn_here_byte_for_byte(tmp_path):
    time, signals = _signals()
    here = plots.run_figures(time, signals, TRACKING, tmp_path / "here", "t", caption="c")
    with FigureProcess() as there:
        paths = there.call("run_figures", time, signals, TRACKING, tmp_path / "there", "t", caption="c")
    assert paths == [tmp_path / "there.png"]
    assert here[0].read_bytes() == paths[0].read_bytes()


def test_an_error_there_is_raised_here_naming_the_file(tmp_path):
    time, signals = _signals()
    with FigureProcess() as there:
        with pytest.raises(OSError) as raised:
            there.call("run_figures", time, signals, TRACKING, tmp_path / "missing" / "figure")
        assert "missing" in str(raised.value.filename)
        # and the process goes on: the next figure is drawn
        assert there.call("run_figures", time, signals, TRACKING, tmp_path / "figure")[0].is_file()


def test_a_process_that_died_costs_only_its_head_start(tmp_path):
    time, signals = _signals()
    with FigureProcess() as there:
        os.kill(there._child.pid, signal.SIGKILL)
        there._child.wait()
        assert there.call("run_figures", time, signals, TRACKING, tmp_path / "figure")[0].is_file()  # drawn here


def test_only_drawing_functions_are_called_there():
    with FigureProcess() as there:
        with pytest.raises(ValueError, match="'save_figure' is not one of run_figures, comparison_figure"):
            there.call("save_figure")


def test_no_process_where_it_would_draw_no_sooner(monkeypatch):
    """Every core busy with a variant of a parallel compare: it sets the variable for its runs."""
    monkeypatch.setenv(IN_PROCESS_ENV, "1")
    assert not worth_a_process()

"""The master's communication grid and the direct simulator's are one rule (fmus/time_grid.py, which the
master's core may import): they agree on every horizon, accepted or refused (issue 37 item 5: they were two
copies, and the direct simulator's lacked the 2**53 bound)."""
import math

import numpy as np
import pytest

from asmc_cosim.fmus.model import step_count
from asmc_cosim.orchestrator.scenario import Experiment, ScenarioError, communication_steps


def _outcome(rule, *args):
    try:
        return rule(*args)
    except ValueError:
        return "refused"


def test_master_and_direct_simulator_agree_on_every_horizon():
    rng = np.random.default_rng(3)
    cases = [(0.0, 20.0, 1e-3), (0.1, 0.7, 0.1), (0.0, 1.0, 0.3), (0.0, 0.0, 1e-3), (1.0, 0.5, 0.1),
             (0.0, 1.0, 0.0), (0.0, 1.0, -1e-3), (0.0, math.inf, 1e-3), (math.nan, 1.0, 0.1), (0.0, 1e-3, 1e-3)]
    for _ in range(500):
        step = float(rng.choice([1e-3, 5e-4, 0.01, 0.05, 0.1, 0.25]))
        start = float(rng.choice([0.0, 0.1, 1.0, -2.0]))
        stop = start + step * int(rng.integers(1, 3000)) + float(rng.choice([0.0, 0.0, step / 3, 1e-12]))
        cases.append((start, stop, step))
    refused = 0
    for start, stop, step in cases:
        master, direct = _outcome(communication_steps, start, stop, step), _outcome(step_count, start, stop, step)
        assert master == direct, (start, stop, step, master, direct)
        refused += master == "refused"
    assert 50 < refused < len(cases) - 50  # both kinds of case are exercised


def test_neither_counts_more_steps_than_a_double_can():
    for rule in (communication_steps, step_count):
        with pytest.raises(ValueError, match=r"at most 2\*\*53"):
            rule(0.0, 1e6, 1e-12)


def test_an_experiment_that_is_not_a_whole_number_of_steps_names_the_setting():
    with pytest.raises(ScenarioError, match=r"^--stop: \[experiment\] the horizon 1.0 s is not a whole number"):
        Experiment.make(0.0, 1.0, 0.3, where="--stop")
    assert Experiment.make(0.0, 20.0, 1e-3).steps == 20000

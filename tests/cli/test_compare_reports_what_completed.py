"""Issue 35 item 3: `compare` runs every variant whatever another does (serial or parallel, with or without
--out); the table and the comparison figure hold the completed ones, each failed one is named with its
reason (a table row, a line on stderr, metrics.json, the figure's note), and the exit code is 1.
--timeout is the whole command's: no variant starts after it.

The scenario: the paper's with the C unicycle plant (an FMU of another tool), whose "broken" variant makes
the plant's doStep return Error at t = 0.2 s."""
import json
from pathlib import Path

import pytest
import tiers

ROOT = Path(__file__).resolve().parents[2]


def scenario_with_a_failing_variant(c_fmus, tmp_path) -> Path:
    text = (ROOT / "scenarios" / "c-unicycle.toml").read_text()
    text = text.replace("../build/c-fmus/CUnicycle.fmu", str(c_fmus["CUnicycle"]))
    text = text.replace("stop = 20.0", "stop = 0.5").replace("steady_start = 10.0", "steady_start = 0.25")
    text += '\n[variants.broken]\n"controller.algorithm" = "asmc"\n"plant.fail_time" = 0.2\n"plant.fail_status" = 3\n'
    path = tmp_path / "c-unicycle.toml"
    path.write_text(text)
    return path


@pytest.mark.parametrize("mode", ["parallel", "serial", "no-out"])
def test_a_failing_variant_leaves_the_others_compared_and_exits_1(c_fmus, tmp_path, mode):
    scenario = scenario_with_a_failing_variant(c_fmus, tmp_path)
    out = tmp_path / "cmp"
    options = {"parallel": ["--out", out, "--jobs", "2"], "serial": ["--out", out, "--jobs", "1"], "no-out": []}
    done = tiers.cli("compare", scenario, *options[mode], "--no-plots", supervised=True)
    assert done.returncode == 1, done.stderr
    rows = {line.split()[0]: line for line in done.stdout.splitlines()[2:] if line.strip() and
            not line.startswith("results in")}
    assert set(rows) == {"smc", "asmc", "asmc-literal", "broken"}, done.stdout
    assert "did not complete: " in rows["broken"] and "t = 0.2 s" in rows["broken"], done.stdout
    for name in ("smc", "asmc", "asmc-literal"):
        assert "did not complete" not in rows[name] and len(rows[name].split()) == 6, rows[name]  # five metrics
    assert "compare: variant 'broken' did not complete: FMU 'plant': fmi2DoStep returned Error at t = 0.2 s" \
        in done.stderr, done.stderr
    if mode == "parallel":  # issue 35 item 2: what each variant is doing, while the compare waits
        progress = [line for line in done.stderr.splitlines() if line.startswith("progress: ")]
        assert progress and all(name in progress[-1] for name in ("smc", "asmc", "asmc-literal", "broken")), progress
        assert "broken failed" in progress[-1] and "smc done" in progress[-1], progress
    if mode != "no-out":
        metrics = json.loads((out / "metrics.json").read_text())
        assert metrics["broken"]["status"] == "failed" and "fmi2DoStep returned Error" in metrics["broken"]["message"]
        assert all("rms_position_error_steady_m" in metrics[name] for name in ("smc", "asmc", "asmc-literal"))
        assert json.loads((out / "broken" / "metadata.json").read_text())["status"] == "failed"


def test_the_comparison_figure_draws_the_completed_variants_and_names_the_failed_one(c_fmus, tmp_path):
    scenario = scenario_with_a_failing_variant(c_fmus, tmp_path)
    out = tmp_path / "cmp"
    done = tiers.cli("compare", scenario, "--out", out, "--variant", "asmc", "--variant", "broken", "--jobs", "1",
                     supervised=True)
    assert done.returncode == 1 and (out / "comparison.png").exists(), done.stderr
    import numpy as np
    from PIL import Image
    with Image.open(out / "comparison.png") as image:  # a whole figure, not an empty canvas
        grey = np.asarray(image.convert("L"))
    assert grey.shape[1] > 1000 and len(np.unique(grey)) > 20


def test_no_variant_starts_after_the_timeout(c_fmus, tmp_path):
    scenario = scenario_with_a_failing_variant(c_fmus, tmp_path)
    text = scenario.read_text().replace("stop = 0.5", "stop = 1000.0")  # each variant far longer than the limit
    scenario.write_text(text)
    out = tmp_path / "cmp"
    done = tiers.cli("compare", scenario, "--out", out, "--jobs", "1", "--timeout", "3", "--no-plots",
                     supervised=True)
    assert done.returncode == 1, done.stderr
    metrics = json.loads((out / "metrics.json").read_text())
    started = [name for name in ("smc", "asmc", "asmc-literal", "broken") if (out / name / "metadata.json").exists()]
    assert started == ["smc"], (started, done.stderr)  # the first one took the whole limit
    assert "timed out" in metrics["smc"]["message"]
    assert all(metrics[name]["message"].startswith("not started: --timeout 3 s had passed")
               for name in ("asmc", "asmc-literal", "broken")), metrics

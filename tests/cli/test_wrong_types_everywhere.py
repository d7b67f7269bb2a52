"""Issue 34 item 5: no command ends in a traceback for any input.  Every key of a scenario file and of a
sweep file gets each wrong TOML type (string, integer, float, boolean, list, table, a huge number) in turn:
exit 2 with a message (or, where the value is a fine one after all, a run), never an internal error."""
import contextlib
import copy
import io
import json

import pytest

from asmc_cosim.orchestrator.cli import main
from asmc_cosim.orchestrator.errors import InputError

WRONG = ["x", 7, 1.5, True, [1, "a"], {"a": 1}, [], -3, 1e308]
TRACKING = {s: "lag.y" for s in ("x", "y", "theta", "x_r", "y_r", "theta_r", "tau_l", "tau_r")}


def toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (int, float)):
        return repr(v)
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, list):
        return "[" + ", ".join(toml_value(x) for x in v) + "]"
    return "{ " + ", ".join(f'"{k}" = {toml_value(x)}' for k, x in v.items()) + " }"


def toml(data: dict, tables: dict[str, int]) -> str:
    """``data`` as TOML; ``tables`` names the keys written as [tables] and how deep their sub-tables go."""
    lines, later = [], []
    for key, value in data.items():
        (later if key in tables and isinstance(value, dict) else lines).append((key, value))
    out = [f'"{k}" = {toml_value(v)}' for k, v in lines]
    for key, value in later:
        subs = {k: v for k, v in value.items() if tables[key] > 1 and isinstance(v, dict)}
        out.append(f"[{key}]")
        out += [f'"{k}" = {toml_value(v)}' for k, v in value.items() if k not in subs]
        for sub, inner in subs.items():
            out.append(f'[{key}."{sub}"]')
            out += [f'"{k}" = {toml_value(v)}' for k, v in inner.items()]
    return "\n".join(out) + "\n"


def leaves(data, path=()):
    for key, value in data.items():
        yield path + (key,)
        if isinstance(value, dict):
            yield from leaves(value, path + (key,))
        elif isinstance(value, list):
            yield from (path + (key, i) for i in range(len(value)))


def mutated(base: dict):
    for path in leaves(base):
        for wrong in WRONG:
            data = copy.deepcopy(base)
            holder = data
            for key in path[:-1]:
                holder = holder[key]
            holder[path[-1]] = wrong
            yield ".".join(map(str, path)), wrong, data


def test_every_key_of_a_scenario_file_with_every_wrong_type_is_refused_or_runs(c_fmus, tmp_path):
    base = {"connections": ["integ.y -> lag.u"], "record": ["lag.y"], "scenario": {"name": "fz", "description": "d"},
            "experiment": {"start": 0.0, "stop": 0.05, "step": 0.01, "algorithm": "jacobi", "extrapolation": "none",
                           "output_interval": 0.02},
            "components": {"integ": {"fmu": str(c_fmus["CIntegrator"]), "parameters": {"u": 1.0}},
                           "lag": {"fmu": str(c_fmus["CLag"]), "parameters": {"T": 0.5}}},
            "variants": {"v": {"lag.T": 0.2}}, "analysis": {"tracking": {**TRACKING, "steady_start": 0.02}}}
    tables = {"scenario": 1, "experiment": 1, "components": 2, "variants": 2, "analysis": 2}
    path, broken = tmp_path / "s.toml", []
    for key, wrong, data in mutated(base):
        path.write_text(toml(data, tables))
        err = io.StringIO()
        with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
            code = main(["run", str(path), "--in-process", "--no-plots", "--quiet", "--out", str(tmp_path / "out")])
        if "Traceback" in err.getvalue() or "internal error" in err.getvalue() or code not in (0, 2):
            broken.append((key, wrong, code, err.getvalue().strip().splitlines()[-1:]))
    assert not broken, broken


def test_every_key_of_a_sweep_file_with_every_wrong_type_is_refused_with_its_key(c_fmus, tmp_path):
    from asmc_cosim.orchestrator.sweep import load_sweep
    scenario = tmp_path / "s.toml"
    scenario.write_text(toml({"experiment": {"stop": 0.05, "step": 0.01},
                              "components": {"lag": {"fmu": str(c_fmus["CLag"])}},
                              "variants": {"v": {"lag.T": 0.2}}, "analysis": {"tracking": TRACKING}},
                             {"experiment": 1, "components": 2, "variants": 2, "analysis": 2}))
    base = {"sweep": {"name": "s", "description": "d", "scenario": str(scenario), "variants": ["v"], "method": "lhs",
                      "samples": 3, "seed": 1, "metrics": ["rms_position_error_steady_m"],
                      "converged_metric": "rms_position_error_steady_m", "converged_below": 0.5, "case_timeout": 10,
                      "experiment": {"stop": 0.04}, "timeseries": {"cases": [0], "signals": ["lag.y"]}},
            "parameters": {"lag.T": {"uniform": [0.1, 1.0], "also": []}, "lag.x0": {"normal": [1.0, 0.1]}}}
    path, broken = tmp_path / "sweep.toml", []
    for key, wrong, data in mutated(base):
        if "." not in key:
            continue  # [sweep] or [parameters] itself
        sweep = data["sweep"]
        nested = {k: sweep.pop(k) for k in ("experiment", "timeseries") if isinstance(sweep.get(k), dict)}
        text = toml({"sweep": sweep}, {"sweep": 1}) + "".join(
            f"[sweep.{k}]\n" + "".join(f'"{a}" = {toml_value(b)}\n' for a, b in v.items()) for k, v in nested.items())
        params = data["parameters"]
        text += "[parameters]\n" + ("".join(f'"{k}" = {toml_value(v)}\n' for k, v in params.items())
                                    if isinstance(params, dict) else "")
        path.write_text(text)
        try:
            load_sweep(path)
        except InputError:
            pass
        except Exception as err:  # a traceback for the user
            broken.append((key, wrong, f"{type(err).__name__}: {err}"))
    assert not broken, broken

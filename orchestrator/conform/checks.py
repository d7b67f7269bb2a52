"""The conformance checks: each one a plain function of a :class:`Context` returning an :class:`Outcome`.

A check makes its calls through :class:`~.host.Host`, which records every call, status and logged
message; the runner (``runner.py``) runs each check in its own child process, so a check may crash or
hang the FMU.  Where the FMI standard forbids a call, the check expects fmi2Error/fmi3Error (Discard
is accepted for doStep, which the standard lets return it); an FMU that returns OK but logs the
refusal at Error gets a warning, one that accepts the call silently a warning or a failure (a failure
where accepting it means computing from an invalid state or writing an undeclared variable).
"""
from __future__ import annotations

import csv
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Optional

from .host import DISCARD, ERROR, FATAL, WARNING, Call, Host, same_bits, status_name, value_text

PASS, WARN, FAIL, NOT_APPLICABLE = "pass", "warning", "fail", "not applicable"


@dataclass
class Outcome:
    """A check's verdict and what the FMU did; ``obligation``, when set, is whose rule the finding breaks,
    in place of the check's (a non-finite output in the normal sequence: a rule the standard does not make)."""
    verdict: str
    observed: str
    obligation: Optional[str] = None


class NotApplicable(Exception):
    """The FMU does not have what the check needs (no state support, no fixed parameter, ...)."""


class Violation(Exception):
    """A call of the normal sequence failed, or a value broke a rule: the check fails with this text."""


class NonFiniteOutput(Violation):
    """An output read with status OK is NaN or infinite: the check fails, as a robustness finding (FMI 2.0.4
    and 3.0 do not forbid it; an importer may trip on it)."""


def exchangeable(variable) -> bool:
    """A scalar of a type the checker reads and writes (FMI 3.0 arrays, Binary and Clock are left out)."""
    return not getattr(variable, "dimensions", None) and variable.type in SCALAR_TYPES


#: The variable types the stepping checks set and read.
SCALAR_TYPES = {"Real", "Integer", "Enumeration", "Boolean", "String", "Float64", "Float32", "Int8", "UInt8",
                "Int16", "UInt16", "Int32", "UInt32", "Int64", "UInt64"}
_FLOATS = ("Real", "Float64", "Float32")
#: The range of each integer type (FMI 2.0 Integer and Enumeration are 32-bit).
_INTEGER_RANGES = {"Integer": 32, "Enumeration": 32, "Int8": 8, "Int16": 16, "Int32": 32, "Int64": 64}
_UNSIGNED_RANGES = {"UInt8": 8, "UInt16": 16, "UInt32": 32, "UInt64": 64}


def inputs_of(model_description) -> list:
    return [v for v in model_description.modelVariables if v.causality == "input" and exchangeable(v)]


class InputTable:
    """The inputs the stepping checks apply: start values, or a CSV (a ``time`` column and one column per
    input, held from each row's time until the next)."""

    def __init__(self, model_description, csv_path: Optional[Path] = None) -> None:
        self.variables = inputs_of(model_description)
        self.rows: list[tuple[float, dict]] = [(-math.inf, {v.name: start_value(v) for v in self.variables})]
        if csv_path is not None:
            self.rows = read_input_csv(csv_path, self.variables)

    def at(self, time: float) -> dict:
        current = self.rows[0][1]
        for row_time, values in self.rows:
            if row_time <= time + 1e-12 * max(1.0, abs(time)):
                current = values
        return current


def start_value(variable) -> Any:
    """A variable's start value in its Python type; 0 (False, "") when it has none."""
    text = variable.start
    kind = variable.type
    if kind == "String":
        return text or ""
    if kind == "Boolean":
        return str(text).lower() in ("true", "1") if text is not None else False
    if kind in _FLOATS:
        return float(text) if text is not None else 0.0
    return int(text) if text is not None else 0


def read_input_csv(path: Path, variables: list) -> list[tuple[float, dict]]:
    """Rows of a CSV input file; raise ValueError naming the file, line and column of a bad cell (not a value
    of the input's type, not finite, outside the input's declared range or its type's)."""
    by_name = {v.name: v for v in variables}
    try:
        with open(path, newline="", encoding="utf-8-sig") as handle:  # -sig: a byte-order mark is not a name
            lines = list(csv.reader(handle))
    except UnicodeDecodeError as err:
        raise ValueError(f"{path}: not a UTF-8 text file ({err.reason} at byte {err.start})") from None
    header = lines[0] if lines else None
    if not header or header[0].strip() != "time":
        raise ValueError(f"{path}: line 1: the first column must be 'time'")
    names = [h.strip() for h in header[1:]]
    unknown = [n for n in names if n not in by_name]
    if unknown:
        raise ValueError(f"{path}: line 1: {', '.join(unknown)} is not an input of the FMU "
                         f"(inputs: {', '.join(by_name) or 'none'})")
    repeated = sorted({n for n in names if names.count(n) > 1})
    if repeated:
        raise ValueError(f"{path}: line 1: column {', '.join(repeated)} appears twice")
    defaults = {v.name: start_value(v) for v in variables}
    rows = []
    for line, cells in enumerate(lines[1:], start=2):
        if not cells:
            continue
        if len(cells) != len(header):
            raise ValueError(f"{path}: line {line}: {len(cells)} values, the header has {len(header)}")
        try:
            time = float(cells[0])
        except ValueError:
            time = math.nan
        if not math.isfinite(time):
            raise ValueError(f"{path}: line {line}: time {cells[0]!r} is not a finite number")
        values = dict(defaults)
        for name, cell in zip(names, cells[1:]):
            variable = by_name[name]
            try:
                values[name] = _parse(variable, cell.strip())
            except ValueError:
                raise ValueError(f"{path}: line {line}, column {name}: {cell!r} is not a "
                                 f"{variable.type} value") from None
            problem = _out_of_range(variable, values[name])
            if problem:
                raise ValueError(f"{path}: line {line}, column {name}: {cell.strip()} {problem}")
        if rows and time < rows[-1][0]:
            raise ValueError(f"{path}: line {line}: time {time} is earlier than the previous row's")
        rows.append((time, values))
    if not rows:
        raise ValueError(f"{path}: no data rows")
    return rows


def _out_of_range(variable, value: Any) -> str:
    """Why a value cannot be an input's (not finite, outside its declared or its type's range), or ''."""
    if isinstance(value, float) and not math.isfinite(value):
        return "is not finite (the checks that feed bad values do so themselves)"
    if variable.type in _INTEGER_RANGES:
        bits = _INTEGER_RANGES[variable.type]
        low, high = -(1 << (bits - 1)), (1 << (bits - 1)) - 1
    elif variable.type in _UNSIGNED_RANGES:
        low, high = 0, (1 << _UNSIGNED_RANGES[variable.type]) - 1
    else:
        low = high = None
    if low is not None and not low <= value <= high:
        return f"is outside the {variable.type} range [{low}, {high}]"
    if variable.type in _FLOATS + tuple(_INTEGER_RANGES) + tuple(_UNSIGNED_RANGES):
        if variable.min is not None and value < float(variable.min):
            return f"is below the input's declared min {variable.min}"
        if variable.max is not None and value > float(variable.max):
            return f"is above the input's declared max {variable.max}"
    return ""


def _parse(variable, text: str) -> Any:
    if variable.type == "String":
        return text
    if variable.type == "Boolean":
        if text.lower() not in ("true", "false", "1", "0"):
            raise ValueError(text)
        return text.lower() in ("true", "1")
    if variable.type in _FLOATS:
        return float(text)
    return int(text)


@dataclass
class Context:
    """What every check is given: the FMU and the stepping plan."""
    model_description: Any
    unzip_dir: str
    inputs: InputTable
    start_time: float
    step_size: float
    steps: int
    path: Path
    calls: list = field(default_factory=list)
    _count: int = 0

    def host(self) -> Host:
        """A new instance (not yet instantiated), named instance1, instance2, ... in the call log."""
        self._count += 1
        return Host(self.model_description, self.unzip_dir, f"instance{self._count}", self.calls)

    @property
    def outputs(self) -> list:
        """The scalar outputs of the types the checker reads (the ones it compares)."""
        return [v for v in self.model_description.modelVariables if v.causality == "output" and exchangeable(v)]

    def compared_outputs(self) -> list:
        """The outputs, for a check that compares them: NotApplicable when there is none."""
        if not self.outputs:
            raise NotApplicable("the FMU has no scalar output to compare")
        return self.outputs

    def once_per_process(self) -> None:
        """NotApplicable for an FMU that may be instantiated only once per process."""
        if getattr(self.model_description.coSimulation, "canBeInstantiatedOnlyOncePerProcess", False):
            raise NotApplicable("canBeInstantiatedOnlyOncePerProcess is declared")

    def time(self, k: int) -> float:
        return self.start_time + k * self.step_size


# --- the normal sequence, shared by the checks ------------------------------------------------
def expect_ok(call_status: int, host: Host, what: str) -> None:
    if call_status > WARNING:
        call = host.calls[-1]
        logged = call.error_logged()
        raise Violation(f"{what} returned {status_name(call_status)}" + (f" ({logged})" if logged else ""))


def started(ctx: Context, stop_time: Optional[float] = None) -> Host:
    """A new instance, initialised with the inputs at the start time; Violation if a call fails."""
    host = ctx.host()
    if not host.instantiate():
        logged = "; ".join(m for _, m in host.calls[-1].logged)
        raise Violation(f"{host.name}: instantiate returned NULL" + (f" ({logged})" if logged else ""))
    initialise(ctx, host, stop_time)
    return host


def initialise(ctx: Context, host: Host, stop_time: Optional[float] = None) -> None:
    expect_ok(host.setup_experiment(ctx.start_time, stop_time), host, "setupExperiment")
    expect_ok(host.enter_initialization_mode(), host, "enterInitializationMode")
    apply_inputs(ctx, host, ctx.start_time)
    expect_ok(host.exit_initialization_mode(), host, "exitInitializationMode")


def apply_inputs(ctx: Context, host: Host, time: float) -> None:
    for variable in ctx.inputs.variables:
        expect_ok(host.set_value(variable, ctx.inputs.at(time)[variable.name]), host, f"setting input {variable.name}")


def read_outputs(ctx: Context, host: Host, time: float) -> list:
    """Every output; Violation when one is a non-finite float read with status OK (never publish NaN)."""
    status, values = host.get_values(ctx.outputs)
    expect_ok(status, host, "reading the outputs")
    for variable, value in zip(ctx.outputs, values):
        if isinstance(value, float) and not math.isfinite(value):
            raise NonFiniteOutput(f"published {variable.name} = {value!r} at t = {time!r} s with status "
                                  f"{status_name(status)} (a non-finite result should not be published as OK)")
    return values


def run_steps(ctx: Context, host: Host, first: int, count: int) -> list[list]:
    """Steps ``first`` .. ``first + count - 1`` with the inputs held over each; the outputs after each.  They
    stop where the FMU asks to end the simulation (``host.ended`` is then its last successful time)."""
    trace = []
    for k in range(first, first + count):
        apply_inputs(ctx, host, ctx.time(k))
        status = host.do_step(ctx.time(k), ctx.step_size)
        ended = host.end_requested(status)
        if ended is not None:
            host.ended = ended
            break
        expect_ok(status, host, f"doStep at t = {ctx.time(k)!r} s")
        trace.append(read_outputs(ctx, host, ctx.time(k + 1)))
    return trace


def ended_note(host: Host) -> str:
    ended = getattr(host, "ended", None)
    return "" if ended is None else f" (the FMU asked to end the simulation at t = {ended!r} s)"


def first_difference(ctx: Context, a: list[list], b: list[list]) -> Optional[str]:
    for k, (row_a, row_b) in enumerate(zip(a, b)):
        for variable, x, y in zip(ctx.outputs, row_a, row_b):
            if not same_bits(x, y):
                return (f"{variable.name} after step {k + 1} (t = {ctx.time(k + 1)!r} s): "
                        f"{value_text(x)} vs {value_text(y)}")
    if len(a) != len(b):
        return f"{len(a)} vs {len(b)} steps completed"
    return None


def closed(*hosts: Host) -> None:
    for host in hosts:
        host.free()


def refused(call: Call, silent: str, discard_allowed: bool = False) -> Outcome:
    """The verdict on a call the standard forbids."""
    logged = call.error_logged()
    said = f"; logged: {logged}" if logged else ""
    status = status_name(call.status)
    if call.status == ERROR or (call.status == DISCARD and discard_allowed):
        return Outcome(PASS, f"{status}{said}")
    if call.status == DISCARD:
        return Outcome(WARN, f"Discard, where the standard asks for Error{said}")
    if call.status >= FATAL:
        return Outcome(FAIL, f"{status}: Fatal declares every instance of the FMU unusable; a refused call is an "
                             f"Error{said}")
    if logged:
        return Outcome(WARN, f"{status}, though it logged the refusal at Error status: {logged}")
    return Outcome(silent, f"{status}, and nothing logged: the call was accepted")


def worst(outcomes: list[tuple[str, Outcome]]) -> Outcome:
    order = [PASS, NOT_APPLICABLE, WARN, FAIL]
    verdict = max((o.verdict for _, o in outcomes), key=order.index)
    return Outcome(verdict, "; ".join(f"{label}: {o.observed}" for label, o in outcomes))


# --- the checks ---------------------------------------------------------------------------------
def check_xml(ctx: Context) -> Outcome:
    from fmpy.validation import validate_fmu
    problems = validate_fmu(str(ctx.path))
    if problems:
        return Outcome(FAIL, f"{len(problems)} problem(s): " + "; ".join(str(p) for p in problems[:5]))
    return Outcome(PASS, "fmpy validate: no problem")


def check_archive(ctx: Context) -> Outcome:
    from ..fmu import FmuLoadError, open_fmu
    try:
        archive = open_fmu(ctx.path)
    except FmuLoadError as err:
        return Outcome(FAIL, str(err))
    return Outcome(PASS, f"safe entries, no DTD, a token, {archive.model_identifier} binary for this platform")


def check_lifecycle(ctx: Context) -> Outcome:
    host = started(ctx)
    trace = run_steps(ctx, host, 0, ctx.steps)
    expect_ok(host.terminate(), host, "terminate")
    closed(host)
    return Outcome(PASS, f"instantiate, setup, initialise, {len(trace)} steps{ended_note(host)}, terminate, free: "
                         f"every call OK, {len(ctx.outputs)} outputs finite")


def _lifecycle_trace(ctx: Context) -> list[list]:
    host = started(ctx)
    try:
        trace = run_steps(ctx, host, 0, ctx.steps)
        expect_ok(host.terminate(), host, "terminate")
    finally:
        closed(host)
    return trace


def check_lifecycle_twice(ctx: Context) -> Outcome:
    ctx.once_per_process()
    ctx.compared_outputs()
    first = _lifecycle_trace(ctx)
    second = _lifecycle_trace(ctx)
    difference = first_difference(ctx, first, second)
    if difference:
        return Outcome(FAIL, f"the second instance, created after the first was freed, differs: {difference}")
    return Outcome(PASS, f"two lifecycles one after the other: both complete, outputs bit-identical over "
                         f"{ctx.steps} steps")


def check_two_instances(ctx: Context) -> Outcome:
    ctx.once_per_process()
    ctx.compared_outputs()
    a = started(ctx)
    b = started(ctx)
    traces: tuple[list, list] = ([], [])
    try:
        for k in range(ctx.steps):  # alternately: shared global state would show
            for host, trace in zip((a, b), traces):
                if getattr(host, "ended", None) is None:
                    trace.extend(run_steps(ctx, host, k, 1))
    finally:
        closed(a, b)
    difference = first_difference(ctx, *traces)
    if difference:
        return Outcome(FAIL, f"two instances alive at once, same inputs, differ: {difference}")
    return Outcome(PASS, f"two instances at once, stepped alternately: outputs bit-identical over {ctx.steps} steps")


def check_step_before_init(ctx: Context) -> Outcome:
    host = ctx.host()
    if not host.instantiate():
        raise Violation("instantiate returned NULL")
    host.do_step(ctx.start_time, ctx.step_size)
    outcome = refused(host.calls[-1], silent=FAIL, discard_allowed=True)
    closed(host)
    return outcome


def check_setup_twice(ctx: Context) -> Outcome:
    host = ctx.host()
    if not host.instantiate():
        raise Violation("instantiate returned NULL")
    expect_ok(host.setup_experiment(ctx.start_time), host, "setupExperiment")
    expect_ok(host.enter_initialization_mode(), host, "enterInitializationMode")
    if ctx.model_description.fmiVersion == "3.0":
        host.enter_initialization_mode()
    else:  # allowed only in Instantiated: a second one before fmi2EnterInitializationMode is allowed
        host.setup_experiment(ctx.start_time)
    outcome = refused(host.calls[-1], silent=WARN)
    closed(host)
    return outcome


def check_terminate_twice(ctx: Context) -> Outcome:
    host = started(ctx)
    run_steps(ctx, host, 0, 1)
    expect_ok(host.terminate(), host, "the first terminate")
    host.terminate()
    outcome = refused(host.calls[-1], silent=WARN)
    closed(host)
    return outcome


def check_step_after_terminate(ctx: Context) -> Outcome:
    host = started(ctx)
    run_steps(ctx, host, 0, 1)
    expect_ok(host.terminate(), host, "terminate")
    host.do_step(ctx.time(1), ctx.step_size)
    outcome = refused(host.calls[-1], silent=FAIL, discard_allowed=True)
    closed(host)
    return outcome


def check_step_size(ctx: Context) -> Outcome:
    outcomes = []
    for step in (0.0, -ctx.step_size, math.inf, math.nan):  # NaN last: a loop that compares with it never ends
        host = started(ctx)
        host.do_step(ctx.start_time, step)
        outcomes.append((f"h = {step!r}", refused(host.calls[-1], silent=FAIL, discard_allowed=True)))
        closed(host)
    return worst(outcomes)


def check_discontinuous_time(ctx: Context) -> Outcome:
    host = started(ctx)
    run_steps(ctx, host, 0, 1)
    host.do_step(ctx.time(1) + 0.5 * ctx.step_size, ctx.step_size)  # skips half a step
    outcome = refused(host.calls[-1], silent=WARN, discard_allowed=True)
    closed(host)
    return outcome


def check_past_stop_time(ctx: Context) -> Outcome:
    host = started(ctx, stop_time=ctx.time(2))
    run_steps(ctx, host, 0, 2)
    host.do_step(ctx.time(2), ctx.step_size)
    outcome = refused(host.calls[-1], silent=FAIL, discard_allowed=True)
    closed(host)
    return outcome


def _different(variable, value: Any) -> Any:
    if isinstance(value, bool):
        return not value
    if isinstance(value, float):
        return value + max(1.0, abs(value)) * 0.5 if math.isfinite(value) else 1.0
    if isinstance(value, int):
        return value + 1
    return (value.decode() if isinstance(value, bytes) else str(value)) + "x"


def _within_range(variable, value: Any) -> Any:
    """Another valid value of an input: :func:`_different`, or towards the other bound when that leaves the
    declared range."""
    other = _different(variable, value)
    if not isinstance(value, (int, float)) or isinstance(value, bool):
        return other
    low = float(variable.min) if variable.min is not None else -math.inf
    high = float(variable.max) if variable.max is not None else math.inf
    if low <= other <= high:
        return other
    below = value - (other - value)
    if low <= below <= high:
        return below
    middle = (value + (high if other > high else low)) / 2  # half way to the nearer bound
    return type(value)(middle) if isinstance(value, int) else middle


def _settable(variables: list) -> Optional[Any]:
    """The first variable of a type the checker can set (floats first)."""
    variables = [v for v in variables if exchangeable(v)]
    floats = [v for v in variables if v.type in ("Real", "Float64")]
    others = [v for v in variables if v.type in ("Integer", "Int32", "Boolean")]
    return (floats + others)[0] if floats + others else None


def _refused_and_kept(ctx: Context, variable, what: str) -> Outcome:
    host = started(ctx)
    run_steps(ctx, host, 0, 1)
    status, before = host.get_value(variable)
    expect_ok(status, host, f"reading {variable.name}")
    host.set_value(variable, _different(variable, before))
    outcome = refused(host.calls[-1], silent=WARN)
    status, after = host.get_value(variable)
    closed(host)
    if status <= WARNING and not same_bits(before, after):
        return Outcome(FAIL, f"{outcome.observed}; and {what} {variable.name} changed from {value_text(before)} to "
                             f"{value_text(after)}")
    return Outcome(outcome.verdict, f"{variable.name}: {outcome.observed}; value unchanged")


def check_fixed_parameter(ctx: Context) -> Outcome:
    variable = _settable([v for v in ctx.model_description.modelVariables
                          if v.causality == "parameter" and v.variability == "fixed"])
    if variable is None:
        raise NotApplicable("no fixed parameter of a numeric or Boolean type")
    return _refused_and_kept(ctx, variable, "the fixed parameter")


def check_set_constant(ctx: Context) -> Outcome:
    variable = _settable([v for v in ctx.model_description.modelVariables if v.variability == "constant"])
    if variable is None:
        raise NotApplicable("no constant of a numeric or Boolean type")
    return _refused_and_kept(ctx, variable, "the constant")


def check_set_output(ctx: Context) -> Outcome:
    variable = _settable(ctx.outputs)
    if variable is None:
        raise NotApplicable("no output of a numeric or Boolean type")
    return _refused_and_kept(ctx, variable, "the output")


def check_unknown_reference(ctx: Context) -> Outcome:
    variables = ctx.model_description.modelVariables
    template = _settable(variables)
    if template is None:
        raise NotApplicable("no variable of a numeric or Boolean type")
    unknown = max(v.valueReference for v in variables) + 1000
    host = started(ctx)
    host.set_value(template, _different(template, start_value(template)), value_reference=unknown)
    setting = refused(host.calls[-1], silent=FAIL)
    host.get_value(template, value_reference=unknown)
    getting = refused(host.calls[-1], silent=FAIL)
    closed(host)
    return worst([(f"set vr {unknown}", setting), (f"get vr {unknown}", getting)])


def _float_inputs(ctx: Context) -> list:
    return [v for v in ctx.inputs.variables if v.type in ("Real", "Float64")]


def _bad_input(ctx: Context, variable, value: float) -> Outcome:
    """Set one input to a bad value after a first step, then step: refused at the set or the step, or
    accepted with finite outputs (a warning), never a non-finite output published as OK."""
    host = started(ctx)
    try:
        run_steps(ctx, host, 0, 1)
        host.set_value(variable, value)
        at_set = host.calls[-1]
        if at_set.status > WARNING:  # Discard: "the value is not accepted" (FMI 3.0 names min/max as a case)
            return refused(at_set, silent=WARN, discard_allowed=True)
        step = host.do_step(ctx.time(1), ctx.step_size)
        if step > WARNING:
            outcome = refused(host.calls[-1], silent=WARN, discard_allowed=True)
            return Outcome(outcome.verdict, f"accepted by the set, {outcome.observed} at the next doStep")
        read_outputs(ctx, host, ctx.time(2))  # Violation when it published a non-finite value
        logged = at_set.error_logged() or host.calls[-2].error_logged()
        if logged:
            return Outcome(WARN, f"OK at the set and the step, though it logged the refusal at Error: {logged}")
        return Outcome(WARN, "accepted silently at the set and the step; the outputs stayed finite")
    finally:
        closed(host)


def check_nan_input(ctx: Context) -> Outcome:
    inputs = _float_inputs(ctx)
    if not inputs:
        raise NotApplicable("no Real input")
    return worst([(v.name, _bad_input(ctx, v, math.nan)) for v in inputs])


def check_out_of_range_input(ctx: Context) -> Outcome:
    bounded = [v for v in _float_inputs(ctx) if v.max is not None or v.min is not None]
    if not bounded:
        raise NotApplicable("no Real input declares a min or max")
    outcomes = []
    for variable in bounded:
        limit = float(variable.max if variable.max is not None else variable.min)
        beyond = limit + max(1.0, abs(limit)) * (1 if variable.max is not None else -1)
        outcomes.append((f"{variable.name} = {beyond!r}", _bad_input(ctx, variable, beyond)))
    return worst(outcomes)


def check_reset_determinism(ctx: Context) -> Outcome:
    ctx.compared_outputs()
    host = started(ctx)
    try:
        first = run_steps(ctx, host, 0, ctx.steps)
        expect_ok(host.reset(), host, "reset")
        initialise(ctx, host)
        second = run_steps(ctx, host, 0, ctx.steps)
    finally:
        closed(host)
    difference = first_difference(ctx, first, second)
    if difference:
        return Outcome(FAIL, f"after reset, the same inputs give other outputs: {difference}")
    return Outcome(PASS, f"reset, initialise, the same inputs: outputs bit-identical over {ctx.steps} steps")


def _capabilities(ctx: Context) -> tuple[bool, bool]:
    cs = ctx.model_description.coSimulation
    return bool(cs.canGetAndSetFMUstate), bool(cs.canSerializeFMUstate)


def _replayed(ctx: Context, save: Callable[[Host], Any], restore: Callable[[Host, Any], None]) -> tuple:
    """(first, second, k): the steps after step k, taken once after ``save`` and once more after ``restore``."""
    ctx.compared_outputs()
    half = max(1, ctx.steps // 2)
    host = started(ctx)
    try:
        run_steps(ctx, host, 0, half)
        if getattr(host, "ended", None) is not None:
            raise NotApplicable(f"the FMU asked to end the simulation at t = {host.ended!r} s, before step {half}, "
                                f"where the state is saved")
        saved = save(host)
        first = run_steps(ctx, host, half, half)
        restore(host, saved)
        second = run_steps(ctx, host, half, half)
    finally:
        closed(host)
    return first, second, half


def _got_state(host: Host) -> Any:
    status, state = host.get_state()
    expect_ok(status, host, "getFMUstate")
    return state


def _put_state(host: Host, state: Any) -> None:
    expect_ok(host.set_state(state), host, "setFMUstate")
    host.free_state(state)


def check_fmu_state(ctx: Context) -> Outcome:
    if not _capabilities(ctx)[0]:
        raise NotApplicable("canGetAndSetFMUstate is not declared")
    first, second, half = _replayed(ctx, _got_state, _put_state)
    difference = first_difference(ctx, first, second)
    if difference:
        return Outcome(FAIL, f"after setFMUstate, the steps from the saved state differ: {difference}")
    return Outcome(PASS, f"get at step {half}, {half} steps, set, the same {half} steps: bit-identical")


def check_serialized_state(ctx: Context) -> Outcome:
    if not all(_capabilities(ctx)):
        raise NotApplicable("canSerializeFMUstate (with canGetAndSetFMUstate) is not declared")

    def save(host: Host) -> bytes:
        state = _got_state(host)
        status, data = host.serialize_state(state)
        expect_ok(status, host, "serializeFMUstate")
        host.free_state(state)
        return data

    def restore(host: Host, data: bytes) -> None:
        status, state = host.deserialize_state(data)
        expect_ok(status, host, "deserializeFMUstate")
        _put_state(host, state)

    first, second, half = _replayed(ctx, save, restore)
    difference = first_difference(ctx, first, second)
    if difference:
        return Outcome(FAIL, f"the deserialised state does not reproduce the steps: {difference}")
    return Outcome(PASS, f"serialised, freed, deserialised, set: the {half} steps after step {half} bit-identical")


def check_early_termination(ctx: Context) -> Outcome:
    host = started(ctx)
    try:
        for k in range(ctx.steps):
            apply_inputs(ctx, host, ctx.time(k))
            status = host.do_step(ctx.time(k), ctx.step_size)
            if status == DISCARD or (status <= WARNING and host.fmi3 and host.terminate_requested):
                query, terminated, last = host.termination_status()
                if not terminated:
                    if status == DISCARD:
                        raise NotApplicable(f"doStep at t = {ctx.time(k)!r} s returned Discard without asking to end "
                                            f"the simulation (a refused step: see the lifecycle check)")
                    continue
                if query > WARNING or not math.isfinite(last) or not (
                        ctx.time(k) - 1e-12 <= last <= ctx.time(k + 1) + 1e-12):
                    return Outcome(FAIL, f"asked to end the simulation at step {k + 1}, but the last successful time "
                                         f"is {last!r} (query {status_name(query)}), not in "
                                         f"[{ctx.time(k)!r}, {ctx.time(k + 1)!r}]")
                return Outcome(PASS, f"asked to end the simulation in the step from t = {ctx.time(k)!r} s; last "
                                     f"successful time {last!r} s")
            expect_ok(status, host, f"doStep at t = {ctx.time(k)!r} s")
    finally:
        closed(host)
    raise NotApplicable(f"the FMU did not ask to end the simulation within {ctx.steps} steps")


def check_output_dependencies(ctx: Context) -> Outcome:
    inputs = [v for v in ctx.inputs.variables if v.type in ("Real", "Float64", "Integer", "Int32", "Boolean")]
    declared = {}
    for unknown in ctx.model_description.outputs:
        if unknown.dependencies is not None and unknown.variable in ctx.outputs:
            declared[unknown.variable.name] = {d.name for d in unknown.dependencies}
    pairs = [(u, name) for u in inputs for name, deps in declared.items() if u.name not in deps]
    if not pairs:
        raise NotApplicable("no output is declared independent of an input")
    host = started(ctx)
    changed = []
    try:
        run_steps(ctx, host, 0, max(1, ctx.steps // 2))
        time = ctx.time(max(1, ctx.steps // 2))
        for variable in inputs:
            independent = [n for u, n in pairs if u is variable]
            if not independent:
                continue
            before = dict(zip([v.name for v in ctx.outputs], read_outputs(ctx, host, time)))
            held = ctx.inputs.at(time)[variable.name]
            expect_ok(host.set_value(variable, _within_range(variable, held)), host, f"setting {variable.name}")
            after = dict(zip([v.name for v in ctx.outputs], read_outputs(ctx, host, time)))
            changed += [f"{n} changed with {variable.name} ({value_text(before[n])} -> {value_text(after[n])})"
                        for n in independent if not same_bits(before[n], after[n])]
            expect_ok(host.set_value(variable, held), host, f"restoring {variable.name}")
    finally:
        closed(host)
    if changed:
        return Outcome(FAIL, "declared independent, but " + "; ".join(changed[:5]))
    return Outcome(PASS, f"{len(pairs)} (input, output) pairs declared independent: each output unchanged when only "
                         f"that input changed, before the next doStep")


# --- what the modelDescription promises, the binary does -----------------------------------------------
def _exact_starts(ctx: Context) -> list:
    """The scalar variables whose start value the FMU must hold before anything is set: initial="exact"
    (a parameter's or an input's default when no initial is written), constants left to constant-values."""
    chosen = []
    for v in ctx.model_description.modelVariables:
        if not exchangeable(v) or v.start is None or v.variability == "constant" or v.causality == "independent":
            continue
        if v.initial == "exact" or (v.initial is None and v.causality in ("parameter", "input")):
            chosen.append(v)
    return chosen


def _same_value(variable, got: Any, declared: Any) -> bool:
    if variable.type == "Float32":  # the XML's decimal is the nearest float, as the FMU holds it
        import struct
        return struct.unpack("<f", struct.pack("<f", declared))[0] == got
    return same_bits(got, declared) if isinstance(got, float) and isinstance(declared, float) else got == declared


def check_start_values(ctx: Context) -> Outcome:
    chosen = _exact_starts(ctx)
    if not chosen:
        raise NotApplicable("no variable declares an exact start value")
    host = ctx.host()
    try:
        if not host.instantiate():
            raise Violation("instantiate returned NULL")
        if not host.fmi3:  # FMI 2.0 allows no get before initialisation mode
            expect_ok(host.setup_experiment(ctx.start_time), host, "setupExperiment")
            expect_ok(host.enter_initialization_mode(), host, "enterInitializationMode")
        status, values = host.get_values(chosen)
        expect_ok(status, host, "reading the start values")
        wrong = [f"{v.name} is {value_text(got)}, the XML says start={v.start}" for v, got in zip(chosen, values)
                 if not _same_value(v, got, start_value(v))]
    finally:
        closed(host)
    where = "after instantiation" if host.fmi3 else "in initialisation mode, before any set"
    if wrong:
        return Outcome(FAIL, f"{where}: " + "; ".join(wrong[:5]))
    return Outcome(PASS, f"{len(chosen)} exact start values read back {where}, as the XML declares them")


def check_constant_values(ctx: Context) -> Outcome:
    constants = [v for v in ctx.model_description.modelVariables
                 if v.variability == "constant" and exchangeable(v) and v.start is not None]
    if not constants:
        raise NotApplicable("no constant with a start value")
    host = started(ctx)
    try:
        seen = []
        status, values = host.get_values(constants)
        expect_ok(status, host, "reading the constants")
        seen.append(("after initialisation", values))
        for k in range(ctx.steps):
            apply_inputs(ctx, host, ctx.time(k))
            step = host.do_step(ctx.time(k), ctx.step_size)
            if host.end_requested(step) is not None:
                break
            expect_ok(step, host, f"doStep {k + 1}")
        status, values = host.get_values(constants)
        expect_ok(status, host, "reading the constants")
        seen.append((f"after {k + 1} steps", values))
    finally:
        closed(host)
    wrong = [f"{v.name} = {value_text(got)} {when}, the XML says {v.start}"
             for when, values in seen for v, got in zip(constants, values) if not _same_value(v, got, start_value(v))]
    if wrong:
        return Outcome(FAIL, "; ".join(wrong[:5]))
    return Outcome(PASS, f"{len(constants)} constants equal their declared value after initialisation and the steps")


def check_declared_variables(ctx: Context) -> Outcome:
    variables = [v for v in ctx.model_description.modelVariables if exchangeable(v) and v.causality != "independent"]
    if not variables:
        raise NotApplicable("no scalar variable of a type the checker reads")
    host = started(ctx)
    refused_ = []
    try:
        for v in variables:  # one call each: a refusal names its variable
            status, _ = host.get_value(v)
            if status > WARNING:
                logged = host.calls[-1].error_logged()
                refused_.append(f"{v.name} (vr {v.valueReference}, {v.type}): {status_name(status)}"
                                + (f" ({logged})" if logged else ""))
    finally:
        closed(host)
    if refused_:
        return Outcome(FAIL, f"{len(refused_)} declared variables the binary does not answer: " + "; ".join(refused_[:5]))
    return Outcome(PASS, f"each of the {len(variables)} declared variables answers its own getter after initialisation")


def check_wrong_type_getter(ctx: Context) -> Outcome:
    if ctx.model_description.fmiVersion != "3.0":
        raise NotApplicable("FMI 2.0 value references are unique per type only: another type's getter may "
                            "rightly answer the same number")
    floats = [v for v in ctx.model_description.modelVariables if v.type == "Float64" and exchangeable(v)
              and v.causality != "independent"]
    if not floats:
        raise NotApplicable("no scalar Float64 variable")
    host = started(ctx)
    try:
        host.get_value(_as_type(floats[0], "Int32"))
        return refused(host.calls[-1], silent=FAIL)
    finally:
        closed(host)


def _as_type(variable, type_name: str):
    """The variable as if it were of ``type_name`` (the same value reference), for a wrong-type call."""
    import copy
    other = copy.copy(variable)
    other.type = type_name
    return other


#: Whose obligation a check tests: a rule the standard puts on the FMU (broken: a non-conformance), a rule it
#: puts on the importer, which the FMU may but need not detect, or something the standard leaves undefined
#: (either: a robustness finding).
FMU, IMPORTER, UNDEFINED = "fmu", "importer", "undefined"
_SM2 = "FMI 2.0.4 §4.2.4 (state machine of the co-simulation slave)"
_SM3 = "FMI 3.0 (the Co-Simulation state machine)"
_DETECT3 = ("FMI 3.0 §2.2.4 (status returned by functions): an FMU that detects an illegal argument or a call "
            "not allowed in the current state must return fmi3Error; detecting it is not required")


@dataclass(frozen=True)
class Check:
    """A check: its id and group, what it requires, the function that runs it, whose obligation it tests
    (:data:`FMU`, :data:`IMPORTER` or :data:`UNDEFINED`) and the rule of the standard it tests, shortened."""
    id: str
    group: str
    requirement: str
    run: Callable[[Context], Outcome]
    obligation: str = FMU
    rule: str = ""


CHECKS = [
    Check("xml", "model description", "modelDescription.xml valid against the FMI schema and rules (fmpy validate)",
          check_xml,
          FMU, "FMI 2.0.4 §2.2 and FMI 3.0 (FMU description schema): an FMU's modelDescription.xml is valid "
          "against the standard's XML schema and its rules"),
    Check("archive", "model description", "a safe archive (no entry outside it, no DTD), a GUID or instantiation "
          "token, a binary for this platform", check_archive,
          FMU, "FMI 2.0.4 §2.3 and FMI 3.0 (FMU distribution): the binary is binaries/<platform>/"
          "<modelIdentifier>; the guid (FMI 2.0) or instantiationToken (FMI 3.0) attribute is required"),
    Check("lifecycle", "lifecycle", "instantiate, setup, initialise, steps, terminate, free: every call OK, every "
          "published value finite", check_lifecycle,
          FMU, f"{_SM2}; {_SM3}: instantiate, setup, enter and exit initialisation, doStep, terminate, free is "
          "the calling sequence every co-simulation FMU supports"),
    Check("lifecycle-twice", "lifecycle", "a second lifecycle in the same process, after the first instance is freed, "
          "gives the same outputs bit for bit", check_lifecycle_twice,
          FMU, "FMI 2.0.4 §2.1.5 and FMI 3.0 §2.3.1: fmiFreeInstance frees everything the instance allocated, "
          "and an FMU can be instantiated many times unless canBeInstantiatedOnlyOncePerProcess"),
    Check("two-instances", "lifecycle", "two instances alive at once, stepped alternately, are independent: the same "
          "outputs bit for bit", check_two_instances,
          FMU, "FMI 2.0.4 §2.1.5 and FMI 3.0 §2.3.1: an FMU can be instantiated many times (provided "
          "canBeInstantiatedOnlyOncePerProcess = false); its instances share no state"),
    Check("step-before-init", "state machine", "doStep before initialisation is refused (Error; Discard tolerated)",
          check_step_before_init,
          IMPORTER, f"{_SM2}; {_SM3}: doStep is allowed after initialisation only, an obligation of the "
          f"importer; {_DETECT3}"),
    Check("setup-twice", "state machine", "fmi2SetupExperiment again in initialisation mode (FMI 3.0: "
          "fmi3EnterInitializationMode twice) is refused with Error", check_setup_twice,
          IMPORTER, f"{_SM2}: fmi2SetupExperiment is allowed in state Instantiated only; {_SM3}: "
          f"fmi3EnterInitializationMode once per run; the importer's obligation; {_DETECT3}"),
    Check("terminate-twice", "state machine", "a second terminate is refused with Error", check_terminate_twice,
          IMPORTER, f"{_SM2}; {_SM3}: terminate is allowed once, before free; the importer's "
          f"obligation; {_DETECT3}"),
    Check("step-after-terminate", "state machine", "doStep after terminate is refused (Error; Discard tolerated)",
          check_step_after_terminate,
          IMPORTER, f"{_SM2}; {_SM3}: no doStep after terminate; the importer's obligation; {_DETECT3}"),
    Check("step-size", "doStep arguments", "doStep with h = 0, h < 0, NaN or Inf is refused", check_step_size,
          IMPORTER, "FMI 2.0.4 §4.2.2 (fmi2DoStep) and FMI 3.0 (fmi3DoStep): communicationStepSize > 0, an argument the "
          f"importer must get right; {_DETECT3}"),
    Check("step-time", "doStep arguments", "doStep whose time is not the previous time plus its step is refused",
          check_discontinuous_time,
          IMPORTER, "FMI 2.0.4 §4.2.2 and FMI 3.0 (fmi3DoStep): currentCommunicationPoint is the previous point plus its "
          f"step, unless an FMU state was set: the importer's obligation; {_DETECT3}"),
    Check("past-stop-time", "doStep arguments", "a step past a defined stopTime is refused (Error; Discard "
          "tolerated)", check_past_stop_time,
          FMU, "FMI 2.0.4 §2.1.6 (fmi2SetupExperiment) and FMI 3.0 §2.3.2 (fmi3EnterInitializationMode): "
          "with stopTimeDefined, if the environment tries to compute past stopTime the FMU has to return Error"),
    Check("fixed-parameter", "variables", "setting a fixed parameter after initialisation is refused with Error; the "
          "value is unchanged", check_fixed_parameter,
          IMPORTER, "FMI 2.0.4 §2.2.7 and FMI 3.0 (model variables: variability fixed: unchanged after "
          "initialisation); in step mode the state machines allow fmiSet for inputs and tunable parameters only, "
          f"an obligation of the importer; {_DETECT3}"),
    Check("set-constant", "variables", "setting a constant is refused with Error; the value is unchanged",
          check_set_constant,
          IMPORTER, "FMI 2.0.4 §2.2.7 and FMI 3.0 (model variables: variability constant: the value never changes); "
          f"setting a constant is not allowed, an obligation of the importer; {_DETECT3}"),
    Check("set-output", "variables", "setting an output is refused with Error; the value is unchanged",
          check_set_output,
          IMPORTER, f"{_SM2}; {_SM3}: fmiSet in step mode is for inputs and tunable parameters, not outputs: "
          f"the importer's obligation; {_DETECT3}"),
    Check("unknown-reference", "variables", "setting or getting a value reference the XML does not declare is refused "
          "with Error", check_unknown_reference,
          IMPORTER, "FMI 2.0.4 §2.1.7 and FMI 3.0 §2.2.6.2 (getting and setting variable values): the value "
          f"references passed are the modelDescription's, the importer's obligation; {_DETECT3}"),
    Check("nan-input", "variables", "a NaN input is refused (at the set or the next doStep); a non-finite output is "
          "never published as OK", check_nan_input,
          UNDEFINED, "neither FMI 2.0.4 nor FMI 3.0 says what an FMU does with a NaN input, nor forbids a NaN "
          "output: a robustness check"),
    Check("out-of-range-input", "variables", "an input beyond its declared min or max is refused (at the set or the "
          "next doStep)", check_out_of_range_input,
          IMPORTER, "FMI 2.0.4 §2.2.7 and FMI 3.0 (model variables: min, max): the bounds of a variable's values; "
          "keeping inputs within them is the importer's obligation, which the FMU may check"),
    Check("reset-determinism", "determinism", "reset, then the same inputs, gives bit-identical outputs",
          check_reset_determinism,
          FMU, "FMI 2.0.4 §2.1.6 and FMI 3.0 §2.3.1 (fmiReset): the FMU goes into the same state as if "
          "it had just been instantiated"),
    Check("fmu-state", "state", "with canGetAndSetFMUstate: get, step, set, step reproduces the steps bit for bit",
          check_fmu_state,
          FMU, "FMI 2.0.4 §2.1.8 and FMI 3.0 §2.2.6.4 (the complete FMU state): with canGetAndSetFMUstate, "
          "fmiSetFMUstate makes the state got before the current one"),
    Check("serialized-state", "state", "with canSerializeFMUstate: serialise, free, deserialise, set reproduces the "
          "steps bit for bit", check_serialized_state,
          FMU, "FMI 2.0.4 §2.1.8 and FMI 3.0 §2.2.6.4: with canSerializeFMUstate, a state serialised and "
          "deserialised is the state got"),
    Check("start-values", "model description", "each exact start value of the XML is the binary's before anything "
          "is set (FMI 3.0: after instantiation; FMI 2.0: in initialisation mode)", check_start_values,
          FMU, "FMI 2.0.4 §2.2.7 (initial = exact: the variable is initialised with its start value) and FMI 3.0 "
          "§2.3.2 (state Instantiated: get returns the start values the modelDescription defines)"),
    Check("constant-values", "model description", "a constant has its declared value, after initialisation and "
          "after the steps", check_constant_values,
          FMU, "FMI 2.0.4 §2.2.7 and FMI 3.0 (model variables: variability constant: the value never changes, "
          "and is its start value)"),
    Check("declared-variables", "model description", "every scalar variable of the XML answers its own type's "
          "getter after initialisation", check_declared_variables,
          FMU, "FMI 2.0.4 §2.1.7 and FMI 3.0 §2.2.6.2: the value references of the modelDescription are the "
          "FMU's; getting one in step mode is allowed"),
    Check("wrong-type-getter", "variables", "FMI 3.0: a Float64 variable got with fmi3GetInt32 is refused with "
          "Error", check_wrong_type_getter,
          IMPORTER, "FMI 3.0 §2.2.6.2: value references are unique across all types, and each variable is got "
          f"with its own type's function, the importer's obligation; {_DETECT3}"),
    Check("early-termination", "termination", "an FMU that asks to end the simulation reports a last successful time "
          "within the step", check_early_termination,
          FMU, "FMI 2.0.4 §4.2.3 (fmi2LastSuccessfulTime) and FMI 3.0 (fmi3DoStep's "
          "lastSuccessfulTime): the time the FMU reached in the step, within it"),
    Check("output-dependencies", "dependencies", "an output declared independent of an input does not change when "
          "only that input changes, within a step", check_output_dependencies,
          FMU, "FMI 2.0.4 §2.2.8 and FMI 3.0 (ModelStructure): an output depends only on the "
          "variables its dependencies attribute lists"),
]
CHECKS_BY_ID = {check.id: check for check in CHECKS}
assert all(check.rule and check.obligation in (FMU, IMPORTER, UNDEFINED) for check in CHECKS)

"""Scenario texts over the C test FMUs (tests/c_fmus): one place for the chain the tests share."""


def lag_scenario(c_fmus, extra_params: str = "", stop: float = 1.0, step: float = 0.01,
                 record: str = '["lag.y", "integ.y"]', integ_u: float = 1.0) -> str:
    """The C integrator (input ``u = integ_u``) feeding the C lag (T = 0.5 s); ``extra_params``: more lines of
    the lag's parameter table (fault switches, ``x0``...)."""
    return f'''
connections = ["integ.y -> lag.u"]
record = {record}
[experiment]
stop = {stop}
step = {step}
[components.integ]
fmu = "{c_fmus['CIntegrator']}"
parameters = {{ u = {integ_u!r} }}
[components.lag]
fmu = "{c_fmus['CLag']}"
[components.lag.parameters]
T = 0.5
{extra_params}
'''

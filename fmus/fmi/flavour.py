"""The FMI version this copy of the package speaks: FMI 2.0 (pythonfmu).

fmus/build.py bundles this file in FMI 2.0 FMUs and flavour3.py, renamed to
flavour.py, in FMI 3.0 FMUs: the guarded base and the adapters are the same
code for both.
"""
from pythonfmu import Fmi2Slave as SlaveBase
from pythonfmu.enums import Fmi2Causality as Causality
from pythonfmu.enums import Fmi2Status as Status
from pythonfmu.enums import Fmi2Variability as Variability
from pythonfmu.variables import Boolean, Integer, Real, String

FMI_VERSION = "2.0"
PREFIX = "fmi2"  # of the FMI function names in messages
TYPES = {"Real": Real, "Integer": Integer, "Boolean": Boolean, "String": String}
TIME_VARIABLE = False  # FMI 3.0 needs an independent "time" variable

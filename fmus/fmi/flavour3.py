"""The FMI version this copy of the package speaks: FMI 3.0 (pythonfmu3).

Bundled as ``fmi/flavour.py`` in the FMI 3.0 FMUs (see flavour.py).  FMI 2.0
Real and Integer variables become Float64 and Int32.
"""
from pythonfmu3 import Fmi3Slave as SlaveBase
from pythonfmu3.enums import Fmi3Causality as Causality
from pythonfmu3.enums import Fmi3Status as Status
from pythonfmu3.enums import Fmi3Variability as Variability
from pythonfmu3.variables import Boolean, Float64, Int32, String

FMI_VERSION = "3.0"
PREFIX = "fmi3"
TYPES = {"Real": Float64, "Integer": Int32, "Boolean": Boolean, "String": String}
TIME_VARIABLE = True

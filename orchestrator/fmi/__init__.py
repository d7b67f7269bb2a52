"""The one FMI binding of the project: statuses and value kinds (:mod:`.types`), the functions of a loaded
binary per version (:mod:`.binding`).  Nothing outside this package names an FMI function to call it."""
from .binding import TERMINATION_REQUESTED, Binding, Fmi2Binding, Fmi3Binding, binding_for
from .types import (DISCARD, ERROR, FATAL, KINDS, NUMERIC_KINDS, OK, PENDING, STATUS_NAMES, WARNING, Kind,
                    kind_name, status_name)

__all__ = ["TERMINATION_REQUESTED", "Binding", "Fmi2Binding", "Fmi3Binding", "binding_for", "DISCARD", "ERROR",
           "FATAL", "KINDS", "NUMERIC_KINDS", "OK", "PENDING", "STATUS_NAMES", "WARNING", "Kind", "kind_name",
           "status_name"]

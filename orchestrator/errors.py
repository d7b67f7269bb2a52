"""The one line between bad input and a defect.

:class:`InputError` is bad input from the user (a file, an option, a value):
the command exits 2 with a message naming it.  Every other exception is a
defect of this program (or of an FMU), never the user's input: exit 1,
"internal error", with the traceback.
"""
from __future__ import annotations


class InputError(ValueError):
    """Bad input from the user: the message names the item and where it is (exit 2)."""

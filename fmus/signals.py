"""Time series indexed by name, one rule for the master's results and the direct simulator's:
``result["plant.x"]`` (or ``result["S1"]``) is one signal, ``result["time"]`` the sample times [s].
Generic (nothing robot-specific): the master's core may import it (tests/master/test_layers.py)."""
from __future__ import annotations

import numpy as np


class Signals:
    """``self[name]`` for a class with ``time`` (an array) and ``signals`` (name -> array) attributes."""

    time: np.ndarray
    signals: dict

    def __getitem__(self, name: str) -> np.ndarray:
        if name == "time":
            return self.time
        try:
            return self.signals[name]
        except KeyError:
            raise KeyError(f"{name!r} was not recorded; recorded: {', '.join(self.signals)}") from None

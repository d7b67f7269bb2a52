"""Markdown tables of the FMU interfaces, generated from the adapters' variable tables.

``python -m asmc_cosim.fmus.interface_doc`` prints them; docs/fmus.md carries the same text
(a test keeps the two equal).
"""
from __future__ import annotations

import importlib

from .build import FMUS
from .model.quantity import GREATER_THAN_ZERO


def interface_table(name: str) -> str:
    """One markdown table: name, causality, variability, type, unit, start, range, description."""
    spec = FMUS[name]
    variables = getattr(importlib.import_module(f"{__package__}.{spec.adapter_module}"), spec.adapter_class).VARIABLES
    lines = [f"### {name}", "",
             "| name | causality | variability | type | unit | start | range | description |",
             "|---|---|---|---|---|---|---|---|"]
    for v in variables:
        start = "" if v.start is None else (f'"{v.start}"' if isinstance(v.start, str) else repr(v.start))
        span = _range(v.min, v.max)
        text = (v.description + (" (direct feedthrough)" if v.feedthrough else "")).replace("|", "\\|")
        lines.append(f"| `{v.name}` | {v.causality} | {v.variability} | {v.type} | {v.unit or ''} | {start} | "
                     f"{span} | {text} |")
    return "\n".join(lines)


def _range(low, high) -> str:
    """"> 0", ">= 0", "[-1e+06, 1e+06]", ...: the declared range as a reader says it."""
    opening = None if low is None else "(0" if low == GREATER_THAN_ZERO else f"[{low:g}"
    if high is None:
        return "" if opening is None else "> 0" if opening == "(0" else f">= {low:g}"
    return f"<= {high:g}" if opening is None else f"{opening}, {high:g}]"


def all_tables() -> str:
    return "\n\n".join(interface_table(name) for name in FMUS)


if __name__ == "__main__":
    print(all_tables())

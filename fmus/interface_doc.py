"""Markdown tables of the FMU interfaces, generated from the adapters' variable tables.

``python -m fmus.interface_doc`` prints them; the README carries the same text
(a test keeps the two equal).
"""
from __future__ import annotations

import importlib

from .build import FMUS


def interface_table(name: str) -> str:
    """One markdown table: name, causality, variability, type, unit, start, range, description."""
    spec = FMUS[name]
    variables = getattr(importlib.import_module(f"{__package__}.{spec.adapter_module}"), spec.adapter_class).VARIABLES
    lines = [f"#### {name}", "",
             "| name | causality | variability | type | unit | start | range | description |",
             "|---|---|---|---|---|---|---|---|"]
    for v in variables:
        start = "" if v.start is None else (f'"{v.start}"' if isinstance(v.start, str) else repr(v.start))
        low = "" if v.min is None else f"{v.min:g}"
        high = "" if v.max is None else f"{v.max:g}"
        span = f"[{low}, {high}]" if (low or high) else ""
        text = (v.description + (" (direct feedthrough)" if v.feedthrough else "")).replace("|", "\\|")
        lines.append(f"| `{v.name}` | {v.causality} | {v.variability} | {v.type} | {v.unit or ''} | {start} | "
                     f"{span} | {text} |")
    return "\n".join(lines)


def all_tables() -> str:
    return "\n\n".join(interface_table(name) for name in FMUS)


if __name__ == "__main__":
    print(all_tables())

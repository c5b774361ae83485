"""Parameter dataclasses from config mappings: one way to refuse unknown keys, for every stage."""

from __future__ import annotations

import dataclasses


def params_from_dict(cls, values: dict | None, what: str = ""):
    """``cls(**values)`` for a dataclass; unknown keys are refused (ValueError naming them and the known ones)."""
    values = dict(values or {})
    known = {f.name for f in dataclasses.fields(cls)}
    unknown = sorted(set(values) - known)
    if unknown:
        label = f"{what} " if what else ""
        raise ValueError(f"unknown {label}parameter(s): {', '.join(unknown)}; expected one of: {', '.join(sorted(known))}")
    return cls(**values)

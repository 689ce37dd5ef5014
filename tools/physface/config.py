"""Stage settings: frozen dataclasses built from a stage's JSON (config.yaml section), unknown keys refused."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import fields
from typing import TypeVar

T = TypeVar("T")


def build_config(cls: type[T], values: Mapping | None, section: str) -> T:
    """``cls(**values)`` after refusing keys that are not fields of ``cls`` (ValueError naming them)."""
    values = dict(values or {})
    known = {f.name for f in fields(cls)}
    unknown = sorted(set(values) - known)
    if unknown:
        raise ValueError(f"unknown {section} setting(s) {', '.join(unknown)}; known: {', '.join(sorted(known))}")
    return cls(**values)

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


def split_seed(name: str) -> tuple[str, int | None]:
    """A model's name and the seed of its suffix: 'CSWL-seed1' -> ('CSWL', 1), 'CSWL' -> ('CSWL', None). Models
    of a seed other than the top-level one are named so (the workflow's and evaluation's one convention)."""
    base, sep, seed = name.rpartition("-seed")
    return (base, int(seed)) if sep and seed.isdigit() else (name, None)

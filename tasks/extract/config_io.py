"""An `ExtractConfig` from plain data (a JSON/YAML mapping, Prefect flow parameters), nested sections included:

    extract_config({"segmenter": "grounded-sam", "tracker": "cotracker",
                    "grounded_sam": {"detector_weights": "/models/grounding-dino-base",
                                     "sam_weights": "/models/sam-vit-huge"},
                    "cotracker": {"weights": "/models/cotracker3_offline.pt2", "input_size": [384, 512]}})

`ExtractConfig(**mapping)` alone would leave the nested sections as dicts. Unknown keys are errors that name them."""
from __future__ import annotations

import dataclasses
import typing

from tasks.errors import BackendError
from tasks.extract.backends import ExtractConfig


def _build(cls, values: dict, where: str):
    if not isinstance(values, dict):
        raise BackendError(f"extraction config {where}: expected a mapping, got {values!r}")
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls)}
    unknown = sorted(set(values) - set(fields))
    if unknown:
        raise BackendError(f"extraction config {where}: unknown setting(s) {', '.join(unknown)}; "
                           f"known: {', '.join(sorted(fields))}")
    out = {}
    for name, value in values.items():
        kind = hints[name]
        if dataclasses.is_dataclass(kind) and isinstance(value, dict):
            value = _build(kind, value, f"{where}.{name}" if where else name)
        elif isinstance(value, list) and (typing.get_origin(kind) is tuple or tuple in typing.get_args(kind)
                                          or any(typing.get_origin(a) is tuple for a in typing.get_args(kind))):
            value = tuple(value)
        out[name] = _checked(value, kind, f"{where}.{name}" if where else name)
    return cls(**out)


def _checked(value, kind, where: str):
    """`value` where the setting is a plain bool, int or float and the value is one: YAML and JSON give "no" or
    "0.5" as strings, which a dataclass would keep, and a non-empty string counts as true."""
    if kind is bool and not isinstance(value, bool):
        raise BackendError(f"extraction config {where}: expected true or false, got {value!r}")
    if kind in (int, float) and (isinstance(value, bool) or not isinstance(value, (int, float))
                                 or kind is int and not isinstance(value, int)):
        raise BackendError(f"extraction config {where}: expected {'an integer' if kind is int else 'a number'}, "
                           f"got {value!r}")
    return value


def extract_config(values: dict | None = None) -> ExtractConfig:
    return _build(ExtractConfig, dict(values or {}), "")

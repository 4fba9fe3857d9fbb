"""The JSON side of a glTF file: light attribute views of its objects (:class:`JsonObject`),
the names errors give them, and the checks of counts and magnitudes every reader applies;
each failure is a :class:`GltfError` naming the file and the object at fault."""

from __future__ import annotations

import json
import re

import numpy as np


class GltfError(ValueError):
    """Malformed or unsupported glTF input; the message names the file and the part at fault."""


def object_name(obj, kind: str, index: int) -> str:
    label = getattr(obj, "name", None)
    return f"{kind} {index}" + (f" ({label!r})" if label else "")


class JsonObject:
    """Attribute access to a glTF JSON object: ``node.mesh`` is the "mesh" property,
    None when absent; nested objects and lists of objects come wrapped too."""

    __slots__ = ("_fields", "_views")

    def __init__(self, fields: dict):
        self._fields = fields
        self._views = {}  # wrapped once: the accessor list is reached thousands of times

    def __getattr__(self, key):
        if key.startswith("__"):
            raise AttributeError(key)
        if key not in self._views:
            self._views[key] = json_view(self._fields.get(key))
        return self._views[key]

    def get(self, key, default=None):
        value = getattr(self, key)
        return default if value is None else value

    __getitem__ = get

    def as_dict(self) -> dict:
        return self._fields


def json_view(value):
    if isinstance(value, dict):
        return JsonObject(value)
    if isinstance(value, list):
        return [json_view(v) for v in value]
    return value


def checked_count(value, what: str, source: str, *, required: bool = False) -> int:
    """A non-negative JSON integer (0 when absent and not ``required``), else GltfError naming ``what``."""
    if value is None:
        if required:
            raise GltfError(f"{source}: {what} is missing")
        return 0
    if isinstance(value, bool) or not isinstance(value, int) or value < 0:
        raise GltfError(f"{source}: {what} must be a non-negative integer, found {json.dumps(value)[:40]}")
    return value


def json_depth(text: str) -> int:
    """How deeply the JSON's arrays and objects nest (strings skipped), without parsing it."""
    bare = re.sub(r'"(?:[^"\\]|\\.)*"', '""', text).encode()
    if not bare:
        return 0
    b = np.frombuffer(bare, dtype=np.uint8)
    steps = np.isin(b, (ord("["), ord("{"))).astype(np.int64) - np.isin(b, (ord("]"), ord("}")))
    return int(np.cumsum(steps).max(initial=0))


#: Largest magnitude of any geometric value read (positions, translations, matrix entries,
#: scales, morph deltas and weights): products of three such values stay inside float32.
MAX_MAGNITUDE = 1e12


def check_magnitude(values: np.ndarray, fail, what: str) -> None:
    """fail(message) when a value is NaN, infinite or beyond MAX_MAGNITUDE; names the first row."""
    a = np.asarray(values, dtype=np.float64)
    if a.size == 0:
        return
    a = a.reshape(len(a), -1) if a.ndim else a.reshape(1, 1)
    bad = ~np.isfinite(a) | (np.abs(np.nan_to_num(a, nan=0.0)) > MAX_MAGNITUDE)
    if bad.any():
        row, col = np.argwhere(bad)[0]
        label = what if a.shape[0] == 1 else f"{what} {row}"
        if not np.isfinite(a[row, col]):
            fail(f"{label} is NaN or infinite ({a[row, col]:g})")
        fail(f"{label} is {a[row, col]:g}, beyond {MAX_MAGNITUDE:g} (float32 arithmetic on it overflows)")

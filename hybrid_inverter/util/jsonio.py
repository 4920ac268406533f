"""Strict JSON everywhere: stdout, reports and store attributes.

JSON (RFC 8259) has no NaN or infinity; Python's ``json`` writes them as ``NaN`` and
``Infinity``, which strict parsers (``jq``, JavaScript, Go, Rust) reject.  Every JSON the
tool writes goes through :func:`dumps`: a non-finite number becomes ``null``, NumPy scalars
and arrays become plain numbers and lists, and anything else non-standard is an error.
"""

from __future__ import annotations

import json
import math
from pathlib import PurePath
from typing import Any

import numpy as np

__all__ = ["to_jsonable", "dumps"]


def to_jsonable(obj: Any) -> Any:
    """``obj`` with non-finite floats as None and NumPy values as Python values."""
    if isinstance(obj, dict):
        return {str(k): to_jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [to_jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return to_jsonable(obj.tolist())
    if isinstance(obj, (bool, np.bool_)):
        return bool(obj)
    if isinstance(obj, (int, np.integer)):
        return int(obj)
    if isinstance(obj, (float, np.floating)):
        x = float(obj)
        return x if math.isfinite(x) else None
    if isinstance(obj, PurePath):
        return str(obj)
    return obj


def dumps(obj: Any, **kwargs: Any) -> str:
    """Strict JSON text of ``obj`` (non-finite numbers as ``null``)."""
    return json.dumps(to_jsonable(obj), allow_nan=False, **kwargs)

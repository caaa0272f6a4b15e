"""The one JSON sanitiser: numpy and pandas values to plain JSON, non-finite floats made explicit.

JSON has no Inf or NaN.  Two spellings are used, each where it round-trips:
``nonfinite="null"`` (records and summaries: ``null`` reads back as "not a
number") and ``nonfinite="repr"`` (study values and fingerprints: ``"inf"``,
``"-inf"``, ``"nan"``, which the study parser reads back as floats).
"""

from __future__ import annotations

import json
import math

import numpy as np


def to_jsonable(obj, nonfinite: str = "null"):
    """``obj`` with dicts, sequences, DataFrames, numpy scalars and arrays made JSON-native.

    Args:
        obj: any nesting of dict / list / tuple / ndarray / DataFrame / scalars.
        nonfinite: ``"null"`` (Inf/NaN → ``None``) or ``"repr"`` (→ ``"inf"`` etc.).
    """
    if isinstance(obj, dict):
        return {str(k): to_jsonable(v, nonfinite) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [to_jsonable(v, nonfinite) for v in obj]
    if hasattr(obj, "to_dict") and hasattr(obj, "columns"):      # a DataFrame, without importing pandas
        return [to_jsonable(r, nonfinite) for r in obj.to_dict(orient="records")]
    if isinstance(obj, np.ndarray):
        return to_jsonable(obj.tolist(), nonfinite)
    if isinstance(obj, (bool, np.bool_)):
        return bool(obj)
    if isinstance(obj, (int, np.integer)):
        return int(obj)
    if isinstance(obj, (float, np.floating)):
        v = float(obj)
        if math.isfinite(v):
            return v
        return None if nonfinite == "null" else repr(v)
    if obj is None or isinstance(obj, str):
        return obj
    return str(obj)


def dumps(obj, nonfinite: str = "null", **kwargs) -> str:
    """``json.dumps`` of :func:`to_jsonable` (strict JSON: never ``Infinity`` or ``NaN``)."""
    return json.dumps(to_jsonable(obj, nonfinite), allow_nan=False, **kwargs)

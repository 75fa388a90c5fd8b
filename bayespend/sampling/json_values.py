"""Values as strict JSON: numbers as floats or None, and run attributes netCDF can store.

:func:`plain_float` turns a statistic into a Python float, or None where it
is NaN or infinite, so that a dict of them is strict JSON (the summaries,
LOO and R-hat of :mod:`bayespend.sampling.posterior` and
:mod:`bayespend.sampling.rhat`).  :func:`encode_attrs` and
:func:`decode_attrs` keep the run metadata of an ``InferenceData``: netCDF
stores str, int and float attributes, the rest is written JSON-encoded and
listed under :data:`JSON_ATTRS_KEY`.  Its own module because neither needs
ArviZ, and both the ArviZ-facing module and the R-hat of independent
ensembles use them.
"""

from __future__ import annotations

import json
import math

import numpy as np

__all__ = ["JSON_ATTRS_KEY", "decode_attrs", "encode_attrs", "plain_float"]

#: Top-level attribute listing the attributes stored JSON-encoded.
JSON_ATTRS_KEY = "bayespend_json_attrs"


def plain_float(x):
    """A Python float (or None for NaN / infinity) from a number.

    Parameters
    ----------
    x : float-like

    Returns
    -------
    float or None
    """
    x = float(x)
    return x if math.isfinite(x) else None


def encode_attrs(attrs):
    """Attributes netCDF can store: str, int and float as they are, the rest as JSON.

    Parameters
    ----------
    attrs : dict or None
        str keys; values str, int, float or JSON-serialisable (numpy arrays
        and scalars become lists and Python numbers).

    Returns
    -------
    dict
        With :data:`JSON_ATTRS_KEY` listing the keys JSON-encoded, if any.

    Raises
    ------
    ValueError
        A key that is not a non-empty str or is :data:`JSON_ATTRS_KEY`, or a
        value that cannot be stored.
    """
    out, encoded = {}, []
    for key, value in (attrs or {}).items():
        if not isinstance(key, str) or not key:
            raise ValueError(f"attrs: key {key!r} must be a non-empty str")
        if key == JSON_ATTRS_KEY:
            raise ValueError(f"attrs: key {JSON_ATTRS_KEY!r} is reserved")
        if isinstance(value, np.generic):
            value = value.item()
        if isinstance(value, str) or (isinstance(value, (int, float))
                                      and not isinstance(value, bool)):
            out[key] = value
            continue
        try:
            out[key] = json.dumps(value, allow_nan=False, sort_keys=True,
                                  default=lambda o: o.tolist() if isinstance(
                                      o, (np.ndarray, np.generic)) else _unencodable(o))
        except (TypeError, ValueError) as err:
            raise ValueError(f"attrs[{key!r}] cannot be stored: {err}") from None
        encoded.append(key)
    if encoded:
        out[JSON_ATTRS_KEY] = json.dumps(encoded)
    return out


def _unencodable(obj):
    raise TypeError(f"{type(obj).__name__} is not JSON-serialisable")


def decode_attrs(attrs):
    """Inverse of :func:`encode_attrs`: attributes as read back, JSON-encoded ones decoded.

    Parameters
    ----------
    attrs : dict
        numpy scalars become Python ones.

    Returns
    -------
    dict
    """
    attrs = {k: (v.item() if isinstance(v, np.generic) else v) for k, v in attrs.items()}
    encoded = json.loads(attrs.pop(JSON_ATTRS_KEY, "[]"))
    for key in encoded:
        if key in attrs:
            attrs[key] = json.loads(attrs[key])
    return attrs

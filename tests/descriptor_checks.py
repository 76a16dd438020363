"""Helpers shared by the tests that compare two analyses of the same runs field by field."""

from __future__ import annotations

import dataclasses

import numpy as np


def assert_equal_descriptors(a, b, rtol: float = 1e-12) -> None:
    """Every field equal: numbers to ``rtol`` times the largest magnitude of their array (or the
    scalar itself), everything else exactly; the colour channels' descriptors too."""
    for f in dataclasses.fields(a):
        x, y = getattr(a, f.name), getattr(b, f.name)
        if f.name == "channels":
            assert x.keys() == y.keys()
            for ch in x:
                assert_equal_descriptors(x[ch], y[ch], rtol)
            continue
        if isinstance(x, (float, np.ndarray, tuple)) and not isinstance(x, bool) and x is not None:
            x, y = np.asarray(x, dtype=np.float64), np.asarray(y, dtype=np.float64)
            assert x.shape == y.shape, f.name
            scale = np.nanmax(np.abs(x)) if np.isfinite(x).any() else 0.0
            np.testing.assert_array_equal(np.isnan(x), np.isnan(y), err_msg=f.name)
            assert np.nanmax(np.abs(x - y), initial=0.0) <= rtol * scale, (f.name, np.nanmax(np.abs(x - y)), scale)
        else:
            _assert_close(x, y, rtol, f.name)


def _assert_close(x, y, rtol: float, where: str) -> None:
    """Lists and dicts (the descriptor's records) item by item; floats to ``rtol`` of themselves."""
    if isinstance(x, dict) and isinstance(y, dict):
        assert x.keys() == y.keys(), where
        for k in x:
            _assert_close(x[k], y[k], rtol, f"{where}.{k}")
    elif isinstance(x, (list, tuple)) and isinstance(y, (list, tuple)):
        assert len(x) == len(y), where
        for k, (a, b) in enumerate(zip(x, y)):
            _assert_close(a, b, rtol, f"{where}[{k}]")
    elif isinstance(x, float) and isinstance(y, float):
        assert abs(x - y) <= rtol * abs(x) or (np.isnan(x) and np.isnan(y)), (where, x, y)
    elif isinstance(x, np.ndarray) and x.dtype.kind == "f":
        assert x.shape == y.shape, where
        scale = np.nanmax(np.abs(x)) if np.isfinite(x).any() else 0.0
        assert np.nanmax(np.abs(x - y), initial=0.0) <= rtol * scale, where
    elif isinstance(x, np.ndarray):
        np.testing.assert_array_equal(x, y, err_msg=where)
    else:
        assert x == y, where

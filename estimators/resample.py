"""Sample-and-hold of one stream at another's times: the latest sample at or before each time, if young enough.

    idx = latest_index(src_t, t, max_age=1.0)    # (N,) index into src_t per t, -1 where none is young enough
    rows = hold(values, idx)                      # (N, k) rows of values (M, k), NaN rows where idx is -1
    before = count_before(src_t, t)               # (N,) how many src_t lie strictly before each t

The same as ``np.searchsorted(src_t, t, side="right") - 1`` with the too-old ones set to -1, and fancy
indexing with NaN fill, in one pass each without temporaries (njit): a one-hour 200 Hz track held against a
25 Hz reference in a few milliseconds. ``src_t`` must be sorted (non-decreasing); ``t`` may be in any order
(a sorted ``t`` is walked in step with ``src_t``, any other binary-searched).
"""

from __future__ import annotations

import numpy as np
from numba import njit

FloatArray = np.ndarray


@njit(cache=True, nogil=True)
def _latest_index(src_t: FloatArray, t: FloatArray, max_age: float) -> np.ndarray:
    n, m = t.shape[0], src_t.shape[0]
    out = np.empty(n, dtype=np.int64)
    ordered = True
    for i in range(1, n):
        if not t[i] >= t[i - 1]:  # (a NaN breaks the order too: searched)
            ordered = False
            break
    j = 0  # while ordered: the count of src_t <= t[i]
    for i in range(n):
        ti = t[i]
        if ordered:
            while j < m and src_t[j] <= ti:
                j += 1
            k = j - 1
        else:
            k = np.searchsorted(src_t, ti, side="right") - 1
        out[i] = k if k >= 0 and ti - src_t[k] <= max_age else -1
    return out


@njit(cache=True, nogil=True)
def _hold(values: FloatArray, idx: np.ndarray) -> FloatArray:
    out = np.empty((idx.shape[0], values.shape[1]))
    for i in range(idx.shape[0]):
        k = idx[i]
        for c in range(values.shape[1]):
            out[i, c] = values[k, c] if k >= 0 else np.nan
    return out


@njit(cache=True, nogil=True)
def _ordered(x: FloatArray) -> bool:
    """Whether ``x`` is non-decreasing (a NaN breaks the order)."""
    for i in range(1, x.shape[0]):
        if not x[i] >= x[i - 1]:
            return False
    return True


@njit(cache=True, nogil=True)
def _count_walked(src_t: FloatArray, t: FloatArray) -> np.ndarray:
    """:func:`count_before` of two non-decreasing arrays, walked in step."""
    out = np.empty(t.shape[0], dtype=np.int64)
    j, m = 0, src_t.shape[0]
    for i in range(t.shape[0]):
        while j < m and src_t[j] < t[i]:
            j += 1
        out[i] = j
    return out


@njit(cache=True, nogil=True)
def index_at_or_before(src_t: FloatArray, t: FloatArray) -> np.ndarray:
    """Per ``t``, the index of the last ``src_t`` at or before it, -1 where none: ``np.searchsorted(src_t, t,
    side="right") - 1`` (int64), walked in one pass when both are sorted; for kernels (float64 arrays)."""
    if _ordered(src_t):
        return _latest_index(src_t, t, np.inf)
    return np.searchsorted(src_t, t, side="right") - 1


def count_before(src_t: FloatArray, t: FloatArray) -> np.ndarray:
    """Per ``t`` (s), how many ``src_t`` lie strictly before it: ``np.searchsorted(src_t, t, side="left")``
    (int64, (N,)), in one pass when both are sorted (non-decreasing; else by that search)."""
    src = np.ascontiguousarray(src_t, dtype=np.float64).reshape(-1)
    at = np.ascontiguousarray(t, dtype=np.float64).reshape(-1)
    if _ordered(src) and _ordered(at):
        return _count_walked(src, at)
    return np.searchsorted(src, at, side="left").astype(np.int64)


def latest_index(src_t: FloatArray, t: FloatArray, max_age: float = np.inf) -> np.ndarray:
    """Per ``t`` (s), the index of the latest ``src_t`` at or before it, -1 where there is none or it is more
    than ``max_age`` s older (int64, (N,))."""
    return _latest_index(np.ascontiguousarray(src_t, dtype=np.float64).reshape(-1),
                         np.ascontiguousarray(t, dtype=np.float64).reshape(-1), float(max_age))


def hold(values: FloatArray, idx: np.ndarray) -> FloatArray:
    """Rows ``idx`` of ``values`` ((M, k), or (M,) as one column) as float64 (N, k), NaN rows where ``idx`` is
    -1 (every other index must be < M)."""
    v = np.asarray(values, dtype=np.float64)
    v = np.ascontiguousarray(v[:, None] if v.ndim == 1 else v if v.ndim == 2 else v.reshape(v.shape[0], -1))
    idx = np.ascontiguousarray(idx, dtype=np.int64)
    if idx.size and int(idx.max()) >= v.shape[0]:
        raise ValueError(f"an index {int(idx.max())} is past the {v.shape[0]} rows")
    return _hold(v, idx)


__all__ = ["count_before", "hold", "index_at_or_before", "latest_index"]

"""Rows of structured arrays seen as message objects, for code written against pymavlink's messages.

The columnar readers (:mod:`backend.link.tlog_columns`, :mod:`backend.link.dataflash_columns`) keep each
message type as one structured array; the per-message decoders of :mod:`backend.link.decode` read
``msg.get_type()`` and attributes. A view is a tuple subclass built per (type, fields): attribute access is
an item lookup, so a row costs one tuple, and rows are made a chunk at a time from whole columns (a
structured array's own ``tolist`` is an order of magnitude slower).
"""

from __future__ import annotations

import functools
import operator
from collections.abc import Callable, Iterator, Mapping
from typing import Any

import numpy as np


@functools.cache
def _cached_view_class(name: str, keys: tuple[str, ...], converters: tuple[tuple[str, Callable[[Any], Any]], ...],
                       methods: tuple[tuple[str, Any], ...]) -> type:
    convert = dict(converters)
    attrs: dict[str, Any] = {"__slots__": (), "_type": name, "_keys": keys}
    for i, key in enumerate(keys):
        get = operator.itemgetter(i)
        if key in convert:
            attrs[key] = property(lambda self, get=get, f=convert[key]: f(get(self)))
        else:
            attrs[key] = property(get)
    attrs["get_type"] = lambda self: self._type
    attrs.update(methods)
    return type(f"{name}_view", (tuple,), attrs)


def view_class(name: str, keys: tuple[str, ...], converters: Mapping[str, Callable[[Any], Any]] | None = None,
               methods: Mapping[str, Any] | None = None) -> type:
    """A tuple subclass for rows ``(keys...)`` of type ``name``: each key an attribute (through its
    converter when it has one), ``get_type()``, and ``methods`` (class attributes: functions or values);
    one class per distinct arguments."""
    return _cached_view_class(name, keys, tuple(sorted((converters or {}).items())),
                              tuple(sorted((methods or {}).items())))


def iter_views(total: int, parts: Mapping[str, tuple[np.ndarray, type]],
               fill: Callable[[int, int, list[Any]], None] | None = None, chunk: int = 1 << 16) -> Iterator[Any]:
    """Views of every row of ``parts`` (type -> (structured array with an ``_index`` field, ascending,
    and its view class)) in ``_index`` order over positions 0..total-1, ``chunk`` positions at a time;
    ``fill(lo, hi, out)`` puts objects at the positions no part covers (out[i] is position lo + i).
    Positions left empty are skipped."""
    index = {name: cols["_index"] for name, (cols, _) in parts.items()}
    for lo in range(0, total, chunk):
        hi = min(lo + chunk, total)
        out: list[Any] = [None] * (hi - lo)
        for name, (cols, cls) in parts.items():
            a, b = np.searchsorted(index[name], (lo, hi))
            if a == b:
                continue
            part = cols[a:b]
            rows = zip(*(part[k].tolist() for k in cls._keys), strict=True)  # per column: fast
            for i, view in zip((part["_index"] - lo).tolist(), map(functools.partial(tuple.__new__, cls), rows),
                               strict=True):
                out[i] = view
        if fill is not None:
            fill(lo, hi, out)
        yield from (v for v in out if v is not None)


__all__ = ["iter_views", "view_class"]

"""Pareto fronts of a sweep: fewer switchings against a little more error (the paper's
conclusion proposes trading one for the other).

A point is on the front when no other point of its group has both a lower (or equal)
switching frequency and a lower (or equal) error, one of them strictly.  Only points that
ran and are not lost (status ok, verdict converged or bounded) take part: a lost point is
no operating point, however rarely it switches.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from ..core.verdict import Verdict
from ..util.status import Status

__all__ = ["front", "fronts"]


def front(cost_a, cost_b) -> np.ndarray:
    """Indices of the non-dominated points of two costs to minimise (NaN points never),
    sorted by ``cost_a``."""
    a = np.asarray(cost_a, np.float64).reshape(-1)
    b = np.asarray(cost_b, np.float64).reshape(-1)
    ok = np.nonzero(np.isfinite(a) & np.isfinite(b))[0]
    order = ok[np.lexsort((b[ok], a[ok]))]  # by a, ties by b
    keep, best = [], np.inf
    for i in order:
        if b[i] < best:
            keep.append(i)
            best = b[i]
    return np.asarray(keep, np.int64)


def fronts(ds, *, error: str = "tracking_error", rate: str = "switching_frequency",
           by: str | None = "f_s") -> list[dict[str, Any]]:
    """The front of switching ``rate`` against ``error`` per value of the axis ``by`` (one
    front when ``by`` is not an axis): for each, the group's value, every eligible point's
    (rate, error) and the front's points with their coordinates."""
    dims = list(ds[error].dims)
    err = np.asarray(ds[error].values, np.float64)
    fsw = np.asarray(ds[rate].values, np.float64)
    usable = np.asarray(ds["status"].values) == Status.OK
    if "verdict" in ds:
        v = np.asarray(ds["verdict"].values)
        usable &= (v == Verdict.CONVERGED) | (v == Verdict.BOUNDED)
    coords = np.stack([np.broadcast_to(np.asarray(ds[d].values).reshape(
        [-1 if k == j else 1 for k in range(len(dims))]), err.shape) for j, d in
        enumerate(dims)], axis=-1).reshape(-1, len(dims))
    group_of = (np.broadcast_to(np.asarray(ds[by].values).reshape(
        [-1 if d == by else 1 for d in dims]), err.shape).reshape(-1)
        if by in dims else np.zeros(err.size))
    out = []
    for g in np.unique(group_of):
        idx = np.nonzero((group_of == g) & usable.reshape(-1))[0]
        on = idx[front(fsw.reshape(-1)[idx], err.reshape(-1)[idx])]
        out.append({
            "group": {by: float(g)} if by in dims else {},
            "points": {"rate": fsw.reshape(-1)[idx], "error": err.reshape(-1)[idx]},
            "front": [{"rate": float(fsw.reshape(-1)[i]), "error": float(err.reshape(-1)[i]),
                       **{d: float(coords[i, k]) for k, d in enumerate(dims)}} for i in on],
        })
    return out

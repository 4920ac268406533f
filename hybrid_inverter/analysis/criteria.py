"""The criteria of the reports' claims: pure functions of measured arrays, each able to fail.

A claim of ``reproduce --beyond`` states a finding; its criterion is one of these functions,
applied to the run's data, and its verdict is what the function returns.  Each is tested
with a case that meets it and one that does not (``tests/test_criteria.py``), so that a
criterion a wrong implementation would pass is caught.  Thresholds are arguments, and the
reports say where each value comes from.
"""

from __future__ import annotations

import numpy as np

__all__ = ["within_one_cell", "monotone", "loglog_slope", "divides_rate", "ratio_within",
           "sufficient", "settles_at_offset", "matches_drop", "sign_switch", "fewer_switchings",
           "dominated", "all_below", "shares_as_predicted", "smaller_everywhere", "bound_holds"]


def _near(a, b) -> np.ndarray:
    """Where ``b``'s class is ``a``'s at the point or at one of its grid neighbours (one
    step along any axis; no wrap-around)."""
    near = a == b
    for axis in range(a.ndim):
        for shift in (1, -1):
            nb = np.roll(a, shift, axis=axis)
            valid = np.ones(a.shape, bool)
            edge = [slice(None)] * a.ndim
            edge[axis] = 0 if shift == 1 else -1  # np.roll wraps around: not a neighbour
            valid[tuple(edge)] = False
            near |= valid & (nb == b)
    return near


def within_one_cell(simulated, estimated) -> dict:
    """Whether an estimated class map is right to within one grid cell of the simulated one.

    At a point where the estimate differs, a grid neighbour (one step along any axis) must
    have the estimated class in the simulation, and one must have the simulated class in
    the estimate: the two maps' boundaries lie at most one cell apart, which no finer
    statement can resolve on this grid (an estimate of one class everywhere fails wherever
    the simulation has a region of another).  Points either side does not compute (-1) are
    left out.  Returns ``holds`` (and some points compared), ``n`` compared, ``agree`` (the
    fraction equal), ``off_boundary`` (the points wrong by more than a cell).
    """
    sim = np.asarray(simulated)
    est = np.asarray(estimated)
    known = (sim >= 0) & (est >= 0)
    off = known & ~(_near(sim, est) & _near(est, sim))
    n = int(known.sum())
    return {"holds": bool(n > 0 and not off.any()), "n": n,
            "agree": float(np.mean(sim[known] == est[known])) if n else float("nan"),
            "off_boundary": int(off.sum())}


def monotone(a, axis: int, increasing: bool) -> bool:
    """Whether every line of ``a`` along ``axis`` is strictly monotone over its finite
    values (NaN: left out); False when no line has two finite values."""
    a = np.asarray(a, np.float64)
    m = np.moveaxis(a, axis, -1).reshape(-1, a.shape[axis])
    compared = False
    for line in m:
        v = line[np.isfinite(line)]
        if v.size < 2:
            continue
        compared = True
        d = np.diff(v)
        if not (np.all(d > 0) if increasing else np.all(d < 0)):
            return False
    return compared


def loglog_slope(x, y) -> float:
    """The least-squares slope of log y against log x over the finite, positive points
    (NaN with fewer than two)."""
    x, y = np.asarray(x, np.float64), np.asarray(y, np.float64)
    ok = np.isfinite(x) & np.isfinite(y) & (x > 0) & (y > 0)
    if ok.sum() < 2:
        return float("nan")
    return float(np.polyfit(np.log(x[ok]), np.log(y[ok]), 1)[0])


def divides_rate(rate, m, kept, tol: float) -> dict:
    """Whether a minimum dwell of m samples divides the switching rate: rate(m) m / rate(1)
    within ``tol`` of 1 at every point ``kept`` (``rate``, ``kept`` ``(f_s, m)``; ``m``
    ``(m,)`` with 1 among it).  Returns ``holds``, ``worst`` (the largest |ratio - 1|)."""
    rate, m = np.asarray(rate, np.float64), np.asarray(m, np.float64)
    kept = np.asarray(kept, bool)
    one = np.flatnonzero(m == 1)
    if one.size == 0:
        return {"holds": False, "worst": float("nan")}
    with np.errstate(invalid="ignore", divide="ignore"):
        off = np.abs(rate * m[None, :] / rate[:, one[:1]] - 1.0)
    # (m = 1 itself is 0 off by construction: only the dwells judge)
    use = kept & kept[:, one[:1]] & np.isfinite(off) & (m != 1)[None, :]
    worst = float(off[use].max()) if use.any() else float("nan")
    return {"holds": bool(use.sum() >= 2 and worst <= tol), "worst": worst}


def ratio_within(measured, expected, tol: float) -> bool:
    """Whether every ratio measured / expected (finite ones; at least two) is within
    ``tol`` of 1."""
    measured, expected = np.asarray(measured, np.float64), np.asarray(expected, np.float64)
    with np.errstate(invalid="ignore", divide="ignore"):
        r = measured / expected
    ok = np.isfinite(r)
    return bool(ok.sum() >= 2 and np.all(np.abs(r[ok] - 1.0) <= tol))


def sufficient(predicted, holds) -> bool:
    """Whether a sufficient condition is borne out: every point ``predicted`` (stable,
    certified) ``holds`` (tracks, ...), and some point is predicted at all."""
    predicted, holds = np.asarray(predicted, bool), np.asarray(holds, bool)
    return bool(predicted.any() and not np.any(predicted & ~holds))


def settles_at_offset(error, offset, own, where, tol: float, minimum: int = 3) -> dict:
    """Whether a mismatched controller's error settles where the theory puts it: at every
    point ``where``, |error - offset| <= (1 + ``tol``) ``own``.

    ``error``: the simulated fundamental error; ``offset``: the predicted offset of the
    mismatch (:func:`hybrid_inverter.model.theory.mismatch`); ``own``: the law's own sampling
    error (its error where the model is the plant).  The two add as phasors, so their
    magnitudes differ by at most ``own`` (the triangle inequality); ``tol`` allows the
    sampling error's change with the plant.  Needs ``minimum`` such points.  Returns
    ``holds``, ``n``, ``worst`` (the largest |error - offset| / own).
    """
    error, offset = np.asarray(error, np.float64), np.asarray(offset, np.float64)
    where = np.asarray(where, bool) & np.isfinite(offset)
    with np.errstate(invalid="ignore"):
        gap = np.abs(error - offset) / float(own)
    n = int(where.sum())
    worst = float(np.nanmax(gap[where])) if n else float("nan")
    holds = bool(n >= minimum and np.all(np.isfinite(error[where]))
                 and np.all(gap[where] <= 1.0 + tol))
    return {"holds": holds, "n": n, "worst": worst}


def matches_drop(error, drop, own, tol: float) -> dict:
    """Whether the load's voltage is off by a line's drop: |error - drop| <= (1 + ``tol``)
    ``own`` at every line (the drop and the law's own error ``own`` add as phasors)."""
    error, drop = np.asarray(error, np.float64), np.asarray(drop, np.float64)
    off = np.abs(error - drop)
    worst = float(np.max(off)) if off.size else float("nan")
    return {"holds": bool(off.size >= 2 and np.all(np.isfinite(off))
                          and np.all(off <= (1.0 + tol) * float(own))), "worst": worst}


def sign_switch(synchronised, k_p, L_line, L_crit: float, band: float) -> dict:
    """Whether the droop's sign that synchronises switches at ``L_crit``, to within
    ``band`` (a fraction of it): k_p < 0 synchronises at every line below
    (1 - band) L_crit and at none above (1 + band) L_crit, k_p > 0 the other way round
    (``synchronised`` ``(k_p, L_line)``; k_p = 0 is neither).  The lines inside the band
    are not judged, but the grid needs a judged line on either side within twice the band
    (else it does not resolve the claim's precision).  Returns ``holds``, ``below`` and
    ``above`` (the nearest judged lines either side)."""
    sync = np.asarray(synchronised, bool)
    k_p, L = np.asarray(k_p, np.float64), np.asarray(L_line, np.float64)
    lo, hi = L < (1.0 - band) * L_crit, L > (1.0 + band) * L_crit
    judged = lo | hi
    signed = k_p != 0
    expect = np.where(k_p[:, None] < 0, lo[None, :], hi[None, :])
    below = float(L[lo].max()) if lo.any() else float("nan")
    above = float(L[hi].min()) if hi.any() else float("nan")
    resolved = (below >= (1.0 - 2 * band) * L_crit) and (above <= (1.0 + 2 * band) * L_crit)
    return {"holds": bool(resolved and np.any(k_p < 0) and np.any(k_p > 0)
                          and np.array_equal(sync[signed][:, judged],
                                             expect[signed][:, judged])),
            "below": below, "above": above}


def fewer_switchings(front: list[dict], plain: dict, limit: float, factor: float) -> dict:
    """Whether a point of a Pareto ``front`` (``rate``, ``error`` each) errs less than
    ``limit`` at ``factor`` times fewer switchings than the ``plain`` law or more.  Returns
    ``holds``, ``best`` (the least switching such point, or None) and its ``factor``."""
    good = [p for p in front if p["error"] < limit]
    best = min(good, key=lambda p: p["rate"]) if good else None
    got = plain["rate"] / best["rate"] if best else float("nan")
    return {"holds": bool(best is not None and got >= factor), "best": best, "factor": got}


def dominated(front: list[dict], point: dict) -> list[dict]:
    """The points of ``front`` that switch less and err less than ``point`` (none: it is
    on the front)."""
    return [p for p in front if p["rate"] < point["rate"] and p["error"] < point["error"]]


def all_below(values, limit, ok=True) -> bool:
    """Whether every one of ``values`` is finite, below ``limit`` and ``ok`` (some value at
    all)."""
    values = np.asarray(values, np.float64)
    ok = np.broadcast_to(np.asarray(ok, bool), values.shape)
    return bool(values.size and np.all(ok & np.isfinite(values) & (values < limit)))


def shares_as_predicted(error, circulating, lost, where, error_max: float,
                        circulating_max: float) -> bool:
    """Whether parallel inverters share as their closed form says at every point ``where``
    (some at all): sharing ``error`` below ``error_max``, ``circulating`` current below
    ``circulating_max``, none ``lost``."""
    where = np.asarray(where, bool)
    return bool(where.any() and all_below(np.asarray(error)[where], error_max)
                and all_below(np.asarray(circulating)[where], circulating_max)
                and not np.any(np.asarray(lost)[where]))


def smaller_everywhere(a, b) -> bool:
    """Whether ``a`` is below ``b`` at every point (both finite; some point at all)."""
    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    return bool(a.size and np.all(np.isfinite(a) & np.isfinite(b) & (a < b)))


#: Rounding allowed between a certified bound and a measured value (relative): the bound is
#: computed in float64 and the simulation is exact for the sampled system, so nothing else.
ROUNDING = 1e-12


def bound_holds(measured, bound) -> dict:
    """Whether a certified bound holds at every point where it exists (finite): ``measured
    <= bound`` there, with no tolerance beyond :data:`ROUNDING`.  A point without a bound
    (inf: no certificate, NaN: the argument does not apply) is counted, never checked; a
    point with a bound but no measured value (NaN: not run) fails, since the check cannot
    be made there.  Returns ``holds``, the counts and the largest measured / bound."""
    m = np.asarray(measured, np.float64).reshape(-1)
    b = np.asarray(bound, np.float64).reshape(-1)
    bounded = np.isfinite(b)
    with np.errstate(invalid="ignore", divide="ignore"):
        ratio = np.where(bounded, m / b, np.nan)
    bad = bounded & ~(m <= b * (1.0 + ROUNDING))
    return {"holds": bool(bounded.any() and not bad.any()), "n": int(m.size),
            "n_bounded": int(bounded.sum()), "n_no_certificate": int(np.sum(np.isinf(b))),
            "n_not_covered": int(np.sum(np.isnan(b))), "violations": int(bad.sum()),
            "worst_ratio": float(np.nanmax(ratio)) if bounded.any() else float("nan")}

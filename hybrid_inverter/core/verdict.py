"""The sampled-data verdict of a run: converged, bounded, or lost.

Theorem 1 is about the continuous-time law; a sampled law cannot drive the error to zero
(every sample of the "wrong" sign moves it by a step of the ZOH map), so a run ends in one
of three states, decided from its metrics (one definition, for ``simulate`` and sweeps):

* **converged**: the tracking error (max |v_C - v_C_ref| over the last reference period)
  is below ``converged_below`` x V_m;
* **lost**: the run is non-finite or the droop ran out of range; or v_C's fit over the
  last period (its DC and its fundamental) is off the reference's by more than
  ``lost_above`` x V_m at its peak, |DC error| + |fundamental error| (the fundamental as a
  phasor: amplitude and phase; the loop is locked into a large error, or v_C sits on a
  large offset); or the error is still growing: the last period's max error exceeds
  ``growth`` x the previous period's;
* **bounded**: neither: the error stays in a band that does not grow (a sampling ripple;
  a run still converging slowly is bounded too until it gets below the threshold).

Points without a controller (the model is not Hurwitz, or its regulator equations are
singular) get -1 (not computed).
"""

from __future__ import annotations

from enum import IntEnum

import numpy as np

from ..util.status import Status
from ..util.text import printable

__all__ = ["Verdict", "classify", "predict", "kept_tracking", "tracked", "prediction_words",
           "check_threshold", "ThresholdError", "THRESHOLDS", "CONVERGED_BELOW", "LOST_ABOVE",
           "GROWTH", "NOT_COMPUTED"]

#: Defaults: converged below 1 % of V_m (a sweep's ``tracked_below``), lost when the
#: fundamental is off by half of V_m or the per-period error grows by half.
CONVERGED_BELOW = 0.01
LOST_ABOVE = 0.5
GROWTH = 1.5
NOT_COMPUTED = -1


class Verdict(IntEnum):
    CONVERGED = 0
    BOUNDED = 1
    LOST = 2

    @property
    def label(self) -> str:
        return self.name.lower()

    @classmethod
    def describe(cls) -> str:
        return ", ".join(f"{v.value} {v.label}" for v in cls) + f", {NOT_COMPUTED} not computed"


class ThresholdError(ValueError):
    """A verdict threshold out of its range (one line naming it)."""


#: Each threshold's lower bound (exclusive) and what it is: the API and specs check alike.
THRESHOLDS = {"tracked_below": (0.0, "a number > 0 (a fraction of V_m)"),
              "converged_below": (0.0, "a number > 0 (a fraction of V_m)"),
              "lost_above": (0.0, "a number > 0 (a fraction of V_m)"),
              "growth": (1.0, "a number > 1 (a ratio)")}


def check_threshold(name: str, value, where: str = "") -> float:
    """``value`` as a float if it is in ``name``'s range (:data:`THRESHOLDS`); else a
    one-line ThresholdError naming it (``where``: its place, e.g. ``metrics.``)."""
    low, what = THRESHOLDS[name]
    ok = not isinstance(value, bool) and isinstance(value, (int, float, np.integer,
                                                            np.floating))
    if not ok or not (low < float(value) < np.inf):

        raise ThresholdError(f"{where}{name} = {printable(repr(value), 60)} must be {what}")
    return float(value)


def kept_tracking(verdict) -> np.ndarray:
    """Whether each run kept tracking: its verdict is converged or bounded (not lost, and
    computed).  Every derived verdict that says a run settled, tracked or shared asks this
    first (:data:`hybrid_inverter.layers.droop.METRICS`' ``droop_settled``)."""
    v = np.asarray(verdict)
    return (v == Verdict.CONVERGED) | (v == Verdict.BOUNDED)


def prediction_words(theory_status: str, predicted_stable: bool) -> str:
    """What Theorem 1 says of a run, in words: ``predicted stable``, ``NOT predicted stable``
    (its condition fails) or, where its assumptions fail, why there is no prediction
    (``theory_status`` a :class:`~hybrid_inverter.util.status.Status` label)."""
    if theory_status == Status.NOT_COVERED.label:
        return "no theorem covers this law (decentralised, feedforward): no prediction"
    if theory_status == Status.NONLINEAR.label:
        return "no theorem covers a nonlinear load: no prediction"
    if theory_status in (Status.NOT_HURWITZ.label, Status.REGULATOR_SINGULAR.label):
        return f"no prediction: Theorem 1 does not apply ({theory_status})"
    return "predicted stable" if predicted_stable else "NOT predicted stable"


def tracked(status, tracking_error, V_m, below: float = CONVERGED_BELOW) -> np.ndarray:
    """Whether each run tracked: status ok and tracking error < ``below`` V_m (V_m the
    reference's amplitude at the end: under droop, the droop's)."""
    below = check_threshold("tracked_below", below)
    with np.errstate(invalid="ignore"):
        return ((np.asarray(status) == Status.OK)
                & (np.asarray(tracking_error, np.float64)
                   < below * np.asarray(V_m, np.float64)))


def classify(status, tracking_error, previous_error, fundamental_error, V_m, *,
             converged_below: float = CONVERGED_BELOW, lost_above: float = LOST_ABOVE,
             growth: float = GROWTH, dc_error=0.0) -> np.ndarray:
    """The verdict (int8) of each run from its metrics (see the module's docstring;
    ``dc_error`` the DC of v_C - v_C_ref over the last period, with the fundamental error
    the fit's offset).  Raises ThresholdError for a threshold out of range."""
    converged_below = check_threshold("converged_below", converged_below)
    lost_above = check_threshold("lost_above", lost_above)
    growth = check_threshold("growth", growth)
    status = np.asarray(status)
    te, prev, fe = (np.asarray(x, np.float64) for x in (tracking_error, previous_error,
                                                         fundamental_error))
    V_m = np.abs(np.asarray(V_m, np.float64))
    with np.errstate(invalid="ignore"):
        ok = status == Status.OK
        converged = ok & (te < converged_below * V_m)
        growing = np.isfinite(prev) & (te > growth * prev)
        offset = fe + np.abs(np.asarray(dc_error, np.float64))  # the fit's peak error
        lost = ~ok | ~np.isfinite(te) | (offset > lost_above * V_m) | growing
    out = np.where(converged, Verdict.CONVERGED, np.where(lost, Verdict.LOST, Verdict.BOUNDED))
    unrun = np.isin(status, (Status.NOT_HURWITZ, Status.REGULATOR_SINGULAR))
    return np.where(unrun, NOT_COMPUTED, out).astype(np.int8)


def predict(margin_sampled, error_sampled, V_m, *, converged_below: float = CONVERGED_BELOW,
            lost_above: float = LOST_ABOVE) -> np.ndarray:
    """The verdict the sampled-data estimate gives (int8): an estimate, not a theorem
    (DESIGN 5.4).  Lost where V_m ||Gamma_d|| > 1 (``margin_sampled``: past the cutoff the
    bridge cannot give the input the reference needs, and the estimate of the error is
    several times low there) or where the estimated fundamental error
    (``estimated_error_sampled``: :func:`hybrid_inverter.model.theory.sampling_error`, plus the
    fundamental a clipped input loses, :func:`hybrid_inverter.model.theory.clipping_loss`) is
    above ``lost_above`` x V_m; converged below ``converged_below`` x V_m; else bounded, as
    :func:`classify` judges the simulated fundamental.  -1 where there is no estimate (no
    controller, droop, dwell, hysteresis, or a controller model that is not the plant)."""
    converged_below = check_threshold("converged_below", converged_below)
    lost_above = check_threshold("lost_above", lost_above)
    margin = np.asarray(margin_sampled, np.float64)
    err = np.asarray(error_sampled, np.float64)
    V_m = np.abs(np.asarray(V_m, np.float64))
    with np.errstate(invalid="ignore"):
        # past the cutoff the bridge cannot give the input the reference needs: the estimate
        # of the error is then several times low (DESIGN 5.4), its own margin says lost
        lost = (err > lost_above * V_m) | (margin > 1.0)
        converged = (err < converged_below * V_m) & ~lost
    out = np.where(lost, Verdict.LOST, np.where(converged, Verdict.CONVERGED, Verdict.BOUNDED))
    return np.where(np.isfinite(err) & np.isfinite(margin), out, NOT_COMPUTED).astype(np.int8)

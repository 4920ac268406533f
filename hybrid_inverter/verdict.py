"""The sampled-data verdict of a run: converged, bounded, or lost.

Theorem 1 is about the continuous-time law; a sampled law cannot drive the error to zero
(every sample of the "wrong" sign moves it by a step of the ZOH map), so a run ends in one
of three states, decided from its metrics (one definition, for ``simulate`` and sweeps):

* **converged**: the tracking error (max |v_C - v_C_ref| over the last reference period)
  is below ``converged_below`` x V_m;
* **lost**: the run is non-finite or the droop ran out of range; or v_C's fundamental over
  the last period is off the reference's by more than ``lost_above`` x V_m (as a phasor:
  amplitude and phase; the loop is locked into a large error); or the error is still
  growing: the last period's max error exceeds ``growth`` x the previous period's;
* **bounded**: neither: the error stays in a band that does not grow (a sampling ripple;
  a run still converging slowly is bounded too until it gets below the threshold).

Points without a controller (the model is not Hurwitz, or its regulator equations are
singular) get -1 (not computed).
"""

from __future__ import annotations

from enum import IntEnum

import numpy as np

from .status import Status

__all__ = ["Verdict", "classify", "predict", "CONVERGED_BELOW", "LOST_ABOVE", "GROWTH",
           "NOT_COMPUTED"]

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


def tracked(status, tracking_error, V_m, below: float = CONVERGED_BELOW) -> np.ndarray:
    """Whether each run tracked: status ok and tracking error < ``below`` V_m (V_m the
    reference's amplitude at the end: under droop, the droop's)."""
    from .status import Status

    with np.errstate(invalid="ignore"):
        return ((np.asarray(status) == Status.OK)
                & (np.asarray(tracking_error, np.float64)
                   < below * np.asarray(V_m, np.float64)))


def classify(status, tracking_error, previous_error, fundamental_error, V_m, *,
             converged_below: float = CONVERGED_BELOW, lost_above: float = LOST_ABOVE,
             growth: float = GROWTH) -> np.ndarray:
    """The verdict (int8) of each run from its metrics (see the module's docstring)."""
    status = np.asarray(status)
    te, prev, fe = (np.asarray(x, np.float64) for x in (tracking_error, previous_error,
                                                         fundamental_error))
    V_m = np.abs(np.asarray(V_m, np.float64))
    with np.errstate(invalid="ignore"):
        ok = status == Status.OK
        converged = ok & (te < converged_below * V_m)
        growing = np.isfinite(prev) & (te > growth * prev)
        lost = ~ok | ~np.isfinite(te) | (fe > lost_above * V_m) | growing
    out = np.where(converged, Verdict.CONVERGED, np.where(lost, Verdict.LOST, Verdict.BOUNDED))
    unrun = np.isin(status, (Status.NOT_HURWITZ, Status.REGULATOR_SINGULAR))
    return np.where(unrun, NOT_COMPUTED, out).astype(np.int8)


def predict(margin_sampled, error_sampled, V_m, *, converged_below: float = CONVERGED_BELOW,
            lost_above: float = LOST_ABOVE) -> np.ndarray:
    """The verdict the theory predicts (int8) from the predicted fundamental error
    (``predicted_error_sampled``: the sampling error of
    :func:`hybrid_inverter.theory.sampling_error`, plus the fundamental lost where
    V_m ||Gamma_d|| > 1 clips the input, :func:`hybrid_inverter.theory.clipping_loss`):
    lost above ``lost_above`` x V_m, converged below ``converged_below`` x V_m, else
    bounded, as :func:`classify` judges the simulated
    fundamental; -1 where there is no prediction (no controller, droop, dwell, hysteresis,
    or a controller model that is not the plant)."""
    margin = np.asarray(margin_sampled, np.float64)
    err = np.asarray(error_sampled, np.float64)
    V_m = np.abs(np.asarray(V_m, np.float64))
    with np.errstate(invalid="ignore"):
        lost = err > lost_above * V_m
        converged = err < converged_below * V_m
    out = np.where(lost, Verdict.LOST, np.where(converged, Verdict.CONVERGED, Verdict.BOUNDED))
    return np.where(np.isfinite(err) & np.isfinite(margin), out, NOT_COMPUTED).astype(np.int8)

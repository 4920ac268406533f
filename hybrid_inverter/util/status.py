"""Status codes of a result, one enumeration with its messages.

Every per-system result carries one: a run that overflowed, a droop that left its range, or
a point where the theory (and so the controller) does not exist is a status, never a
number that looks like a result.
"""

from __future__ import annotations

from enum import IntEnum

__all__ = ["Status"]


class Status(IntEnum):
    """Why a per-system result is what it is (stored as int8; -1 in a store: not computed)."""

    OK = 0
    NONFINITE = 1
    DROOP = 2
    NOT_HURWITZ = 3
    REGULATOR_SINGULAR = 4
    NOT_COVERED = 5
    NONLINEAR = 6

    @property
    def label(self) -> str:
        """Short name, as ``--json`` and traces print it."""
        return _LABELS[self]

    @property
    def message(self) -> str:
        """One line saying what happened."""
        return _MESSAGES[self]

    @classmethod
    def describe(cls) -> str:
        """``0 ok, 1 non-finite, ...``: the codes for a store's description."""
        return ", ".join(f"{s.value} {s.label}" for s in cls)


_LABELS = {
    Status.OK: "ok",
    Status.NONFINITE: "non-finite",
    Status.DROOP: "droop out of range",
    Status.NOT_HURWITZ: "model not Hurwitz",
    Status.REGULATOR_SINGULAR: "regulator singular",
    Status.NOT_COVERED: "not covered",
    Status.NONLINEAR: "nonlinear load",
}
_MESSAGES = {
    Status.OK: "the run finished with finite values",
    Status.NONFINITE: "the state overflowed (not finite): the run diverged",
    Status.DROOP: "the droop layer commanded an amplitude or frequency out of its range",
    Status.NOT_HURWITZ: "the controller's model A is not Hurwitz: no P solves A^T P + P A = "
                        "-alpha I, Theorem 1 does not apply and the law is undefined (an "
                        "undamped loop in the circuit: give it resistance, e.g. r_L > 0)",
    Status.REGULATOR_SINGULAR: "the regulator equations Pi S = A Pi + B Gamma are singular (a "
                               "transmission zero at the reference frequency): no reference "
                               "state exists",
    Status.NOT_COVERED: "no theorem covers this law (parallel inverters each on its own "
                        "measurements, the decentralised law; the feedforward law): no "
                        "prediction",
    Status.NONLINEAR: "the load is not linear (a diode bridge): Theorem 1 needs a linear "
                      "plant, so no margin is predicted; the law runs on its linear model "
                      "(R_hat) and only the simulation says whether it tracks",
}

"""The plant as a linear circuit: x' = A x + B u, u in {-1, +1}, output v_C = x_1.

The half-bridge applies u V_DC / 2 to the LC filter (inductor L with resistance r_L, capacitor
C); the load sits across C.  State order: v_C, i_L, then the load's own states.  A load type
is one :class:`Load` entry of :data:`LOADS`: its name, its states and its circuit equations,
the values it reads, how the load estimator fits it, how lines to parallel inverters join it
and its initial state's parameters.  Everything else (the program, the text summaries, the
estimator, the parallel circuits of :mod:`hybrid_inverter.model.circuits`) reads it from
there: a load type is added by :func:`register` (and, where it needs a value of its own, a
line of the parameter table in :mod:`hybrid_inverter.model.params`).

    R    C v' = i_L - v/R                       L i_L' = (V_DC/2) u - v - r_L i_L
    RL   C v' = i_L - i_o,   L_o i_o' = v - R i_o          (R and L_o in series)
    RLC  (C + C_o) v' = i_L - v/R - i_Lo,  L_o i_Lo' = v    (R, L_o, C_o in parallel)

``"RLC"`` is the islanding-test load of IEEE 1547; with the defaults L_o = 20 mH and
C_o = 1 / ((2 pi 60)^2 L_o) it resonates at 60 Hz (at the reference it looks like R).

Everything here is NumPy and batched: values broadcast to a batch shape ``S``, matrices
come back as ``S + (n, n)``.  The load type of a batch may vary by system
(:func:`groups`); matrices of one load type have that type's n.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

__all__ = ["Load", "LOADS", "LOAD_NAMES", "L_O_DEFAULT", "C_O_DEFAULT", "circuit", "groups",
           "register", "load_named", "fit_conductance"]

#: Default load inductance (H) and capacitance (F): tuned to resonate at 60 Hz.
L_O_DEFAULT = 20e-3
C_O_DEFAULT = 1.0 / ((2.0 * math.pi * 60.0) ** 2 * L_O_DEFAULT)


def fit_conductance(Y, omega, model) -> dict[str, np.ndarray]:
    """The estimator's fit of a load seen as a conductance: R = 1 / Re Y (NaN where that is
    not a positive finite resistance).  ``Y`` is the load's admittance at ``omega`` (what
    the estimator measures), ``model`` the controller's model values (L_o, C_o)."""
    G = Y.real
    with np.errstate(invalid="ignore", divide="ignore"):
        return {"R": np.where((G > 0) & np.isfinite(G), 1.0 / G, np.nan)}


@dataclass(frozen=True)
class Load:
    """One load type: its name, its states after [v_C, i_L] and its circuit equations.

    ``equations(v)`` takes the circuit values (a dict of arrays broadcast to ``S``: R, L, C,
    V_DC, L_o, C_o, r_L) and returns ``(A, B)`` with shapes ``S + (n, n)``, ``S + (n,)``.
    """

    name: str
    states: tuple[str, ...]
    description: str
    equations: Callable[[dict[str, np.ndarray]], tuple[np.ndarray, np.ndarray]]
    #: the load's own values its equations read, of L_o and C_o (R always): the others are
    #: not part of its circuit (left out of summaries and of the model's comparison)
    values: tuple[str, ...] = ()
    #: the run parameters that give its states' initial values, in the order of
    #: :attr:`states` (a state without one starts at 0)
    initial: tuple[str, ...] = ()
    #: how the load estimator fits it: ``fit(Y, omega, model)`` -> its values (R, and of
    #: :attr:`values` those it can tell) from the admittance Y at omega; NaN where the fit
    #: is not physical (see :func:`fit_conductance`, the default)
    fit: Callable[..., dict[str, np.ndarray]] = fit_conductance
    #: how lines to parallel inverters join it (:mod:`hybrid_inverter.model.circuits`):
    #: ``"series"`` (its current is the lines' sum, v_o = R i + L_o i' with L_o where it
    #: reads it), ``"node"`` (R, L_o and C_o in parallel on a capacitor node of its own) or
    #: None (no circuit with lines: refused)
    lines: str | None = None
    #: with r_L = 0 the bridge, L and the load's inductor make a loop without resistance (a
    #: DC current circulates, A is not Hurwitz: no controller, refused before any work)
    dc_loop: bool = False

    @property
    def n(self) -> int:
        return 2 + len(self.states)

    @property
    def code(self) -> int:
        """Its index: the value of the parameter ``load``."""
        return LOAD_NAMES.index(self.name)


def _empty(v, n):
    shape = np.shape(v["R"])
    A = np.zeros(shape + (n, n))
    B = np.zeros(shape + (n,))
    B[..., 1] = v["V_DC"] / (2.0 * v["L"])  # the bridge drives the filter inductor
    A[..., 1, 0] = -1.0 / v["L"]
    A[..., 1, 1] = -v["r_L"] / v["L"]
    return A, B


def _r(v):
    A, B = _empty(v, 2)
    A[..., 0, 0] = -1.0 / (v["R"] * v["C"])
    A[..., 0, 1] = 1.0 / v["C"]
    return A, B


def _rl(v):
    A, B = _empty(v, 3)
    A[..., 0, 1] = 1.0 / v["C"]
    A[..., 0, 2] = -1.0 / v["C"]
    A[..., 2, 0] = 1.0 / v["L_o"]
    A[..., 2, 2] = -v["R"] / v["L_o"]
    return A, B


def _rlc(v):
    A, B = _empty(v, 3)
    C = v["C"] + v["C_o"]
    A[..., 0, 0] = -1.0 / (v["R"] * C)
    A[..., 0, 1] = 1.0 / C
    A[..., 0, 2] = -1.0 / C
    A[..., 2, 0] = 1.0 / v["L_o"]
    return A, B


def _fit_rl(Y, omega, model):
    with np.errstate(invalid="ignore", divide="ignore"):
        Z = 1.0 / Y
        R, L_o = Z.real, Z.imag / omega
    return {"R": np.where((R > 0) & np.isfinite(R), R, np.nan),
            "L_o": np.where((L_o > 0) & np.isfinite(L_o), L_o, np.nan)}


def _fit_rlc(Y, omega, model):  # C_o with the model's L_o
    with np.errstate(invalid="ignore", divide="ignore"):
        C_o = (Y.imag + 1.0 / (omega * np.asarray(model["L_o"]))) / omega
    return {**fit_conductance(Y, omega, model),
            "C_o": np.where((C_o > 0) & np.isfinite(C_o), C_o, np.nan)}


#: The load types, in the order of their index (the value of the parameter ``load``).
LOADS: list[Load] = [
    Load("R", (), "a resistor R across C (the paper)", _r, lines="series"),
    Load("RL", ("i_o",), "R in series with L_o across C; i_o is the load current", _rl,
         values=("L_o",), initial=("i_o0",), fit=_fit_rl, lines="series"),
    Load("RLC", ("i_Lo",), "R, L_o and C_o in parallel across C (IEEE 1547 islanding test); "
         "i_Lo is the current of L_o", _rlc, values=("L_o", "C_o"), initial=("i_o0",),
         fit=_fit_rlc, lines="node", dc_loop=True),
]


class _Names(Sequence):
    """The load types' names, as they are registered now (a live view of :data:`LOADS`)."""

    def __getitem__(self, i):
        return tuple(load.name for load in LOADS)[i]

    def __len__(self) -> int:
        return len(LOADS)

    def __repr__(self) -> str:
        return repr(tuple(self))


LOAD_NAMES: Sequence[str] = _Names()


def register(load: Load) -> Load:
    """Add a load type (its index is the next one); ValueError if its name is taken."""
    if load.name in LOAD_NAMES:
        raise ValueError(f"load type {load.name!r} exists already")
    unknown = set(load.values) - {"L_o", "C_o"}
    if unknown or load.lines not in (None, "series", "node"):
        raise ValueError(f"load type {load.name!r}: values are among L_o, C_o and lines is "
                         "'series', 'node' or None")
    LOADS.append(load)
    return load


def load_named(name: str) -> Load:
    """The load type called ``name`` (KeyError names the known ones)."""
    for load in LOADS:
        if load.name == name:
            return load
    raise KeyError(f"unknown load type {name!r}: known are {', '.join(LOAD_NAMES)}")


#: The circuit values a load's equations read, plant names (the model's add ``_hat``).
VALUES = ("R", "L", "C", "V_DC", "L_o", "C_o", "r_L")


def circuit(load: Load, values: dict[str, np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """``(A, B)`` of ``load`` for circuit values broadcast together (see :class:`Load`)."""
    arrays = np.broadcast_arrays(*(np.asarray(values[k], np.float64) for k in VALUES))
    return load.equations(dict(zip(VALUES, arrays, strict=True)))


def groups(codes) -> list[tuple[Load, np.ndarray]]:
    """The load types present in a flat array of load indices, with their positions."""
    codes = np.asarray(codes).reshape(-1)
    return [(LOADS[int(c)], np.nonzero(codes == c)[0]) for c in np.unique(codes)]


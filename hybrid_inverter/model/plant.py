"""The plant as a linear circuit: x' = A x + B u, u in {-1, +1}, output v_C = x_1.

The half-bridge applies u V_DC / 2 to the LC filter (inductor L with resistance r_L, capacitor
C); the load sits across C.  State order: v_C, i_L, then the load's own states.  A load type
is one :class:`Load` entry of :data:`LOADS`: its name, its states and its circuit equations.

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
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

__all__ = ["Load", "LOADS", "LOAD_NAMES", "L_O_DEFAULT", "C_O_DEFAULT", "circuit", "groups"]

#: Default load inductance (H) and capacitance (F): tuned to resonate at 60 Hz.
L_O_DEFAULT = 20e-3
C_O_DEFAULT = 1.0 / ((2.0 * math.pi * 60.0) ** 2 * L_O_DEFAULT)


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

    @property
    def n(self) -> int:
        return 2 + len(self.states)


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


#: The load types, in the order of their index (the value of the parameter ``load``).
LOADS: tuple[Load, ...] = (
    Load("R", (), "a resistor R across C (the paper)", _r),
    Load("RL", ("i_o",), "R in series with L_o across C; i_o is the load current", _rl),
    Load("RLC", ("i_Lo",), "R, L_o and C_o in parallel across C (IEEE 1547 islanding test); "
         "i_Lo is the current of L_o", _rlc),
)
LOAD_NAMES = tuple(load.name for load in LOADS)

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


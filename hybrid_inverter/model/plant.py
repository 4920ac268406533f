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
    rectifier  C v' = i_L - i_o,  C_dc v_dc' = |i_o| - v_dc / R_1,
               i_o = sgn(v) max(|v| - v_dc - 2 V_f, 0) / R_s   (a diode bridge, IEC 62040-3)
    rectifier_ls  the same bridge behind a line inductance L_s in series with R_s:
               C v' = i_L - i_s,  L_s i_s' = v - R_s i_s - sgn(i_s) (v_dc + 2 V_f),
               C_dc v_dc' = |i_s| - v_dc / R_1; a diode turns off where i_s reaches 0
    harmonic   C v' = i_L - v/R - sum_h i_h,  i_h = I_h sin(h omega t + phi_h), h = 3, 5, ..., 13
               (a current source of harmonics beside R; each i_h and its quadrature a state
               pair turning at h omega, so the ZOH stays exact)

A load may be piecewise linear (:attr:`Load.modes`): besides its linear circuit (mode 0)
it has modes m >= 1, each an affine circuit x' = A_m x + B_m u + F_m that holds where its
guard c_m . x > d_m holds (the first that does); the mode is decided from the sampled state,
like the switch, and each mode has its exact ZOH.  The rectifier's modes are the bridge
conducting one way or the other; mode 0 is the bridge blocking.  A load that is not linear
has no theorem of its own: its controller runs on a linear model (:attr:`Load.model`).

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

__all__ = ["Load", "LOADS", "LOAD_NAMES", "L_O_DEFAULT", "C_O_DEFAULT", "circuit", "pieces",
           "groups", "register", "load_named", "fit_conductance", "VALUES", "HARMONICS",
           "mode_of"]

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
    #: the names of its modes after mode 0 (a piecewise-linear load); :attr:`pieces` gives
    #: their circuits
    modes: tuple[str, ...] = ()
    #: ``pieces(v)`` -> one ``(A, B, F, c, d)`` per mode of :attr:`modes`: the affine
    #: circuit x' = A x + B u + F of the mode (shapes ``S + (n, n)``, ``S + (n,)``,
    #: ``S + (n,)``) and its guard c . x > d (``S + (n,)``, ``S``); ``v`` holds the
    #: sampling period ``dt`` too (a guard may look one step ahead)
    pieces: Callable[[dict[str, np.ndarray]], list] | None = None
    #: per mode of :attr:`modes`, the states it sets to 0 at the sample before its step (a
    #: diode's current where it has turned off): its A_d's columns of them are zero
    resets: tuple[tuple[int, ...], ...] = ()
    #: the load type the controller models it with (None: itself); a load that is not
    #: linear needs one (the law's P, Pi and Gamma come from a linear circuit)
    model: str | None = None
    #: each state's unit and meaning, in the order of :attr:`states` (traces)
    units: tuple[tuple[str, str], ...] = ()
    #: ``sizing(v, V_m, omega)`` -> its values where the parameters leave them to a rule (a
    #: value given as 0: the rectifier's R_s, R_1, C_dc from S), the others as given
    sizing: Callable[..., dict[str, np.ndarray]] | None = None
    #: ``pattern()`` -> the (n, n) bool mask of the A_d entries that can be nonzero (None:
    #: every one): the step leaves out the others' terms (the build checks they are 0)
    pattern: Callable[[], np.ndarray] | None = None
    #: ``start(p, idx, t)`` -> its states' values at time t, ``(len(idx), n - 2)``, for
    #: systems ``idx`` of flat parameters ``p``: a load whose states are sources set from
    #: parameters (at t = 0, and where a scheduled run switches to it); None: from
    #: :attr:`initial`
    start: Callable[..., np.ndarray] | None = None

    @property
    def n(self) -> int:
        return 2 + len(self.states)

    @property
    def n_modes(self) -> int:
        """Its circuit's modes: 1 for a linear load."""
        return 1 + len(self.modes)

    @property
    def linear(self) -> bool:
        """Whether it is a linear circuit (no modes)."""
        return not self.modes

    @property
    def covered(self) -> bool:
        """Whether Theorem 1 covers it: a linear passive circuit its own controller models
        (not a piecewise-linear load, nor one with sources, which run on a model)."""
        return self.model is None

    @property
    def model_load(self) -> Load:
        """The load type of the controller's model (itself where it is linear)."""
        return self if self.model is None else load_named(self.model)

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


def _rectifier(v):  # blocking: the bridge carries no current, C_dc discharges into R_1
    A, B = _empty(v, 3)
    A[..., 0, 1] = 1.0 / v["C"]
    A[..., 2, 2] = -1.0 / (v["R_1"] * v["C_dc"])
    return A, B


def size_rectifier(v, V_m, omega):
    """IEC 62040-3's reference nonlinear load for apparent power S at U = V_m / sqrt 2 (the
    rules as widely quoted from its Annex E): R_s dissipates 4 % of S (R_s = 0.04 U^2 / S),
    R_1 66 % at the rectified voltage U_c = 1.22 U (R_1 = U_c^2 / (0.66 S)), and
    C_dc = 7.5 / (f R_1) keeps the ripple near 5 %.  A value given (> 0) is kept."""
    U2 = np.asarray(V_m, np.float64) ** 2 / 2.0
    S = np.asarray(v["S"], np.float64)
    f = np.asarray(omega, np.float64) / (2.0 * math.pi)
    with np.errstate(divide="ignore", invalid="ignore"):
        R_s = np.where(v["R_s"] > 0, v["R_s"], 0.04 * U2 / S)
        R_1 = np.where(v["R_1"] > 0, v["R_1"], 1.22**2 * U2 / (0.66 * S))
        C_dc = np.where(v["C_dc"] > 0, v["C_dc"], 7.5 / (f * R_1))
    return {**v, "R_s": R_s, "R_1": R_1, "C_dc": C_dc}


def _rectifier_pieces(v):
    """The bridge conducting: s = +1 (v_C > v_dc + 2 V_f, i_o = (v_C - v_dc - 2 V_f) / R_s)
    and s = -1 (v_C < -(v_dc + 2 V_f), i_o = (v_C + v_dc + 2 V_f) / R_s)."""
    out = []
    R_s, C, C_dc, drop = v["R_s"], v["C"], v["C_dc"], 2.0 * v["V_f"]
    for s in (1.0, -1.0):
        A, B = _rectifier(v)
        F = np.zeros(B.shape)
        # i_o = (v_C - s v_dc - s drop) / R_s;  C v_C' = i_L - i_o;  C_dc v_dc' = s i_o - ...
        A[..., 0, 0] = -1.0 / (R_s * C)
        A[..., 0, 2] = s / (R_s * C)
        F[..., 0] = s * drop / (R_s * C)
        A[..., 2, 0] = s / (R_s * C_dc)
        A[..., 2, 2] = -1.0 / (R_s * C_dc) - 1.0 / (v["R_1"] * C_dc)
        F[..., 2] = -drop / (R_s * C_dc)
        c = np.zeros(B.shape)
        c[..., 0], c[..., 2] = s, -1.0
        out.append((A, B, F, c, drop))
    return out


def _rectifier_ls(v):  # blocking: no line current, C_dc discharges into R_1
    A, B = _empty(v, 4)
    A[..., 0, 1] = 1.0 / v["C"]
    A[..., 2, 2] = -1.0 / (v["R_1"] * v["C_dc"])
    return A, B


def size_rectifier_ls(v, V_m, omega):
    """:func:`size_rectifier`, and L_s where given as 0: a 3 % line reactance at S,
    omega L_s = 0.03 U^2 / S (the tool's own rule: IEC 62040-3 leaves the line to the test
    set-up)."""
    v = size_rectifier(v, V_m, omega)
    U2 = np.asarray(V_m, np.float64) ** 2 / 2.0
    with np.errstate(divide="ignore", invalid="ignore"):
        L_s = np.where(v["L_s"] > 0, v["L_s"],
                       0.03 * U2 / (np.asarray(omega, np.float64) * np.asarray(v["S"])))
    return {**v, "L_s": L_s}


def _rectifier_ls_pieces(v):
    """The bridge conducting s = +1 and s = -1 behind L_s, then blocking.

    Conducting s: L_s i_s' = v_C - R_s i_s - s (v_dc + 2 V_f), C_dc v_dc' = s i_s - v_dc / R_1.
    Its guard: the line current one step ahead (Euler) flows its way,
    s (i_s + dt (v_C - R_s i_s - s (v_dc + 2 V_f)) / L_s) > 0: from i_s = 0 that is the
    diodes' turn-on (|v_C| > v_dc + 2 V_f, the right sign), while conducting it holds until
    the current would reach 0 within the step.  Both cannot hold (their sum is
    -2 dt (v_dc + 2 V_f) / L_s < 0).  Blocking (no guard held): i_s is set to 0 at the
    sample (:attr:`Load.resets`: a current the step's exact flow carried a little past 0
    does not linger) and stays there.
    """
    out = []
    L_s, R_s, C, C_dc, drop = v["L_s"], v["R_s"], v["C"], v["C_dc"], 2.0 * v["V_f"]
    k = v["dt"] / L_s
    for s in (1.0, -1.0):
        A, B = _rectifier_ls(v)
        F = np.zeros(B.shape)
        A[..., 0, 3] = -1.0 / C
        A[..., 3, 0] = 1.0 / L_s
        A[..., 3, 2] = -s / L_s
        A[..., 3, 3] = -R_s / L_s
        F[..., 3] = -s * drop / L_s
        A[..., 2, 3] = s / C_dc
        c = np.zeros(B.shape)
        c[..., 0], c[..., 2], c[..., 3] = s * k, -k, s * (1.0 - k * R_s)
        out.append((A, B, F, c, k * drop))
    A, B = _rectifier_ls(v)
    out.append((A, B, np.zeros(B.shape), np.zeros(B.shape), np.full(np.shape(L_s), -np.inf)))
    return out


#: The harmonic orders of the ``harmonic`` load's current source.
HARMONICS = (3, 5, 7, 9, 11, 13)


def _harmonic(v):
    A, B = _r({**v})
    n = 2 + 2 * len(HARMONICS)
    A2, B2 = _empty(v, n)
    A2[..., :2, :2] = A
    for i, h in enumerate(HARMONICS):  # i_h and its quadrature: a rotation at h omega
        s, c = 2 + 2 * i, 3 + 2 * i
        A2[..., 0, s] = -1.0 / v["C"]  # i_h leaves the capacitor
        A2[..., s, c] = h * v["omega"]
        A2[..., c, s] = -h * v["omega"]
    return A2, B2


def _harmonic_pattern():
    n = 2 + 2 * len(HARMONICS)
    mask = np.zeros((n, n), bool)
    mask[:2] = True  # v_C and i_L see every state
    for i in range(len(HARMONICS)):  # a source pair sees only itself
        mask[2 + 2 * i:4 + 2 * i, 2 + 2 * i:4 + 2 * i] = True
    return mask


def _harmonic_start(p, idx, t):
    omega = np.asarray(p.reference.omega, np.float64)[idx]
    out = []
    for h in HARMONICS:
        I = np.asarray(getattr(p.plant, f"I{h}"), np.float64)[idx]
        phase = h * omega * t + np.radians(np.asarray(getattr(p.plant, f"phi{h}"))[idx])
        out += [I * np.sin(phase), I * np.cos(phase)]
    return np.stack(out, axis=-1)


#: The load types, in the order of their index (the value of the parameter ``load``).
LOADS: list[Load] = [
    Load("R", (), "a resistor R across C (the paper)", _r, lines="series"),
    Load("RL", ("i_o",), "R in series with L_o across C; i_o is the load current", _rl,
         values=("L_o",), initial=("i_o0",), fit=_fit_rl, lines="series",
         units=(("A", "load current (through R and L_o)"),)),
    Load("RLC", ("i_Lo",), "R, L_o and C_o in parallel across C (IEEE 1547 islanding test); "
         "i_Lo is the current of L_o", _rlc, values=("L_o", "C_o"), initial=("i_o0",),
         fit=_fit_rlc, lines="node", dc_loop=True, units=(("A", "current of the load's "
                                                           "inductor L_o"),)),
    Load("rectifier", ("v_dc",), "the IEC 62040-3 reference nonlinear load: a diode bridge "
         "through R_s into C_dc parallel R_1 (sized from S, or given); the controller models "
         "it as R_hat", _rectifier, values=("S", "R_s", "R_1", "C_dc", "V_f"),
         initial=("v_dc0",), modes=("conducting +", "conducting -"),
         pieces=_rectifier_pieces, model="R", units=(("V", "rectified voltage on C_dc"),),
         sizing=size_rectifier),
    Load("harmonic", tuple(f"{q}{h}" for h in HARMONICS for q in ("i_h", "q_h")),
         "R beside a current source of the harmonics h = 3, 5, ..., 13 (I_h, phi_h); the "
         "controller models it as R_hat", _harmonic, model="R", pattern=_harmonic_pattern,
         start=_harmonic_start,
         units=tuple(u for h in HARMONICS for u in (
             ("A", f"harmonic current source, order {h}"),
             ("A", f"its quadrature (order {h}, a quarter period ahead)")))),
    Load("rectifier_ls", ("v_dc", "i_s"), "the IEC 62040-3 diode bridge of rectifier behind "
         "a line inductance L_s in series with R_s (L_s sized as a 3 % line reactance, or "
         "given); a diode turns off where the line current reaches 0; the controller models "
         "it as R_hat", _rectifier_ls, values=("S", "R_s", "R_1", "C_dc", "V_f", "L_s"),
         initial=("v_dc0",), modes=("conducting +", "conducting -", "blocking"),
         pieces=_rectifier_ls_pieces, resets=((), (), (3,)), model="R",
         units=(("V", "rectified voltage on C_dc"), ("A", "line current into the bridge")),
         sizing=size_rectifier_ls),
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
    unknown = set(load.values) - set(VALUES[5:])
    if unknown or load.lines not in (None, "series", "node"):
        raise ValueError(f"load type {load.name!r}: values are among {', '.join(VALUES[5:])} "
                         "and lines is 'series', 'node' or None")
    if bool(load.modes) != (load.pieces is not None) or (load.modes and load.model is None):
        raise ValueError(f"load type {load.name!r}: a piecewise-linear load has its modes, "
                         "their pieces and a linear model")
    LOADS.append(load)
    return load


def load_named(name: str) -> Load:
    """The load type called ``name`` (KeyError names the known ones)."""
    for load in LOADS:
        if load.name == name:
            return load
    raise KeyError(f"unknown load type {name!r}: known are {', '.join(LOAD_NAMES)}")


#: The circuit values a load's equations read, plant names (the model's add ``_hat``):
#: the filter's, then the loads' own (a load reads R and those of its :attr:`Load.values`).
VALUES = ("R", "L", "C", "V_DC", "r_L", "L_o", "C_o", "S", "R_s", "R_1", "C_dc", "V_f",
          "L_s")


def _broadcast(values: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    names = [k for k in VALUES + ("omega", "dt") if k in values]
    arrays = np.broadcast_arrays(*(np.asarray(values[k], np.float64) for k in names))
    return dict(zip(names, arrays, strict=True))


def circuit(load: Load, values: dict[str, np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """``(A, B)`` of ``load`` (its mode 0) for circuit values broadcast together (see
    :class:`Load`; values it does not read may be left out)."""
    return load.equations(_broadcast(values))


def mode_of(modes: list, x: np.ndarray) -> np.ndarray:
    """The mode of states ``x`` (``(..., n)``): the first of ``modes`` (the pieces'
    ``(A, B, F, c, d)``, as :func:`pieces` gives them) whose guard c . x > d holds, its
    index from 1; 0 where none does (the step's rule, in its row form in
    :mod:`hybrid_inverter.core.step`)."""
    x = np.asarray(x, np.float64)
    if x.ndim == 1:  # one state (a replay's sub-step: the same rule without array set-up)
        return next((m for m, p in enumerate(modes, start=1) if p[3] @ x > p[4]), 0)
    out = np.zeros(x.shape[:-1], np.int64)
    for m in range(len(modes), 0, -1):  # the first that holds wins
        c, d = modes[m - 1][3], modes[m - 1][4]
        out = np.where(np.einsum("...n,...n->...", np.broadcast_to(c, x.shape), x)
                       > np.asarray(d), m, out)
    return out


def pieces(load: Load, values: dict[str, np.ndarray]) -> list:
    """The modes after mode 0 of a piecewise-linear ``load``: ``(A, B, F, c, d)`` each
    (see :attr:`Load.pieces`); ``[]`` for a linear load."""
    return [] if load.pieces is None else load.pieces(_broadcast(values))


def groups(codes) -> list[tuple[Load, np.ndarray]]:
    """The load types present in a flat array of load indices, with their positions."""
    codes = np.asarray(codes).reshape(-1)
    return [(LOADS[int(c)], np.nonzero(codes == c)[0]) for c in np.unique(codes)]


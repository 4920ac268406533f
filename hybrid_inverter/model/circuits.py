"""The circuits of 1 to N half-bridges on one load, and their theory.

N inverters, each with its own filter inductor L_j (resistance r_L,j) and DC supply V_DC,j,
feed one node: their filter capacitors C_j are in parallel there (no line impedance), and
the load of any load type (:mod:`hybrid_inverter.model.plant`) sits across the node:

    (sum_j C_j) v' = sum_j i_Lj - i_load          L_j i_Lj' = (V_DC,j / 2) u_j - v - r_L,j i_Lj

State order: v_C, i_L1, the load's own state (RL: i_o; RLC: i_Lo, with C_o joining the
node's capacitance), then i_L2 .. i_LN (:func:`current_row`): one inverter's state is the
single half-bridge's.  B is n x N (column j drives inverter j's inductor).

The regulator equations (DESIGN.md 5.5) Pi S = A Pi + B Gamma, with Gamma N x 2, need N - 1
conditions besides v_C = z1: the intended sharing.  Inverter j feeds its own capacitor and
the share s_j of the rest (default equal shares, 1 / N each): its output current
i_oj = i_Lj - C_j v_C' is s_j of the sum,

    Pi[i_oj] = s_j sum_k Pi[i_ok]      (j = 1 .. N - 1; the shares sum to 1)

With P from A^T P + P A = -alpha I and e = x - Pi z, the centralised law u_j = -sign((B^T P
e)_j) gives V' <= -alpha |e|^2 - 2 sum_j |(B^T P e)_j| (1 - V_m ||Gamma_j||): it tracks when
V_m ||Gamma_j|| < 1 for every j (:func:`solve`), certified by cvxpy as for one inverter
(:func:`hybrid_inverter.analysis.certify.certify_centralised`).
A must be Hurwitz: with N >= 2 bridges whose inductors are all lossless
(r_L = 0) a current circulating between them is undamped (L_1 i_1' - L_2 i_2' depends on
the inputs only), A has an eigenvalue at 0 and the theorem does not apply (status "not
Hurwitz"); any r_L > 0 in all but one inverter damps it.  Each u_j needs the whole error
e; the decentralised law (each inverter on its own measurements) is not covered by this
argument.

For a batch: each system's inverter values (:func:`values`, :func:`shares`,
:func:`counts`, :func:`has_lines`), the plant and both laws' gains (:func:`design`), the
controller model's values (:func:`circuit_values`, :func:`model_is_plant`) and Theorem 1's
margin of the plant (:func:`plant_margin`).  Lines (R_line, L_line) give each inverter its
own node: see :func:`native_rows`.  The per-inverter results of a run are the layer
:mod:`hybrid_inverter.layers.parallel`'s.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any

import numpy as np

from ..util.status import Status
from . import plant as plant_mod
from . import theory
from .params import MAX_INVERTERS, MODEL_NAME, PER_INVERTER_DROOP, ParameterError, Params

__all__ = ["circuit", "regulator", "Centralised", "solve", "Circuit", "native_rows",
           "equations", "pieces", "values", "shares", "counts", "has_lines", "check_lines",
           "Design", "design", "is_parallel", "centralised_model", "output_impedance",
           "critical_line_inductance", "circuit_values", "model_is_plant", "plant_margin",
           "present"]


def _per_inverter(name: str, value, n: int) -> np.ndarray:
    v = np.asarray(value, np.float64).reshape(-1)
    if v.size == 1:
        v = np.repeat(v, n)
    if v.size != n:
        raise ValueError(f"{name}: {v.size} values for {n} inverters (give one, or one per "
                         "inverter)")
    if not np.all(np.isfinite(v)):
        raise ValueError(f"{name}: every value must be a finite number")
    return v


def current_row(n_load: int, q: int) -> int:
    """The state index of inverter q's inductor current when the load's own circuit has
    ``n_load`` states (v_C, i_L1, the load's): 1 for the first, after the load's states for
    the others (so one inverter's state is the single half-bridge's)."""
    return 1 if q == 0 else n_load + q - 1


@dataclass(frozen=True)
class Circuit:
    """N half-bridges and their load, batched over ``S``, in the native state order of
    :func:`native_rows`: the dynamics and the linear outputs the laws and metrics read."""

    A: np.ndarray  # S + (n, n)
    B: np.ndarray  # S + (n, N)
    v_load: np.ndarray  # S + (n,): the load's voltage, as a row of the state
    i_out: np.ndarray  # S + (N, n): each inverter's output current (past its capacitor)
    load_state: np.ndarray | None  # S + (n,): the load's own state (RL i_o, RLC i_Lo)
    rows: dict[str, list[int]]  # native_rows

    def __iter__(self):  # A, B = circuit(...)
        return iter((self.A, self.B))


def native_rows(load, N: int, lines: bool) -> dict[str, list[int]]:
    """Where a circuit's states are (``load`` a :class:`~hybrid_inverter.model.plant.Load`
    or its name).  No line: v_C (the node), i_L1, the load's states (RL i_o, RLC i_Lo),
    i_L2 .. i_LN.  With lines: v_C1, i_L1, (a node load) its inductor's current, i_L2 ..
    i_LN, v_C2 .. v_CN, i_line1 .. i_lineN, (a node load) the load's voltage v_o (a series
    load's current is the lines' sum, no state of its own).  Keys: v (each inverter's
    capacitor voltage), iL, load, line, vo."""
    if isinstance(load, str):
        load = plant_mod.load_named(load)
    node = lines and load.lines == "node"
    own = list(range(2, load.n)) if (node or not lines) else []
    base = 2 + len(own)
    iL = [1] + [base + q - 1 for q in range(1, N)]
    if not lines:
        return {"v": [0] * N, "iL": iL, "load": own, "line": [], "vo": [0]}
    off = base + N - 1
    return {"v": [0] + [off + q - 1 for q in range(1, N)], "iL": iL, "load": own,
            "line": [off + N - 1 + q for q in range(N)],
            "vo": [off + 2 * N - 1] if node else []}


def equations(kind, per: dict[str, np.ndarray], load_values: dict[str, np.ndarray],
              line: dict[str, np.ndarray] | None = None) -> Circuit:
    """The circuit of a batch: ``per`` maps L, C, V_DC, r_L to arrays ``S + (N,)`` (inverter
    j's value in column j), ``load_values`` the load's values to arrays ``S`` (R, L_o, C_o,
    and a load with its own values or a guard those too: :func:`circuit_values`); ``line``
    R_line, L_line (``S + (N,)``, L_line > 0) gives each inverter its own capacitor node and
    line to the load, None puts every capacitor on the load's node.  A piecewise-linear load
    gives its mode 0 here, its other modes :func:`pieces`."""
    if line is not None:
        return _with_lines(kind, *(np.asarray(per[k], np.float64)
                                   for k in ("L", "C", "V_DC", "r_L")), load_values, line)
    # the load's equations with one lumped inverter give the node's and the load's rows
    A1, _ = plant_mod.circuit(kind, _lumped(per, load_values))
    return _on_node(kind, A1, per)


def _lumped(per, load_values) -> dict[str, np.ndarray]:
    """The circuit values of one lumped inverter on the node: every capacitor (their sum),
    an inductor of 1 H driven by 1 V per unit of u (its rows are replaced by each
    inverter's own, :func:`_on_node`)."""
    C = np.asarray(per["C"], np.float64)
    S = C.shape[:-1]
    return {**load_values, "L": np.ones(S), "C": C.sum(axis=-1), "V_DC": np.full(S, 2.0),
            "r_L": np.zeros(S)}


def _on_node(kind, A1, per) -> Circuit:
    """N inverters on one node from the lumped circuit ``A1`` (``S + (m, m)``, the load
    type's single-inverter state order): its rows and columns stay, its inductor current
    (column 1) is the inverters' sum, and each inverter has its own inductor's row."""
    L, C, V_DC, r_L = (np.asarray(per[k], np.float64) for k in ("L", "C", "V_DC", "r_L"))
    N = L.shape[-1]
    S = L.shape[:-1]
    m = kind.n
    rows = native_rows(kind, N, False)
    n = m + N - 1
    A = np.zeros(S + (n, n))
    B = np.zeros(S + (n, N))
    A[..., :m, :m] = A1
    C_node = 1.0 / A1[..., 0, 1]  # the node's capacitance (with C_o for RLC)
    for j in range(N):
        r = rows["iL"][j]
        A[..., 2:m, r] = A1[..., 2:m, 1]  # (a load's rows reading the inverters' current)
        A[..., 0, r] = 1.0 / C_node
        A[..., r, :] = 0.0
        A[..., r, 0] = -1.0 / L[..., j]
        A[..., r, r] = -r_L[..., j] / L[..., j]
        B[..., r, j] = V_DC[..., j] / (2.0 * L[..., j])
    v_load = np.zeros(S + (n,))
    v_load[..., 0] = 1.0
    i_out = np.zeros(S + (N, n))
    for j in range(N):  # i_Lj - C_j v_C'
        i_out[..., j, :] = -C[..., j, None] * A[..., 0, :]
        i_out[..., j, rows["iL"][j]] += 1.0
    state = None
    if rows["load"]:
        state = np.zeros(S + (n,))
        state[..., rows["load"][0]] = 1.0
    return Circuit(A, B, v_load, i_out, state, rows)


def pieces(kind, per: dict[str, np.ndarray], load_values: dict[str, np.ndarray]) -> list:
    """The modes after mode 0 of N inverters on one node with a piecewise-linear load
    (``per``, ``load_values``: :func:`equations`): ``(A, B, F, c, d)`` each in the circuit's
    state order, B ``S + (n, N)`` (one column per inverter), built from the load's pieces
    (:func:`hybrid_inverter.model.plant.pieces`) of one lumped inverter as
    :func:`equations` builds mode 0: its affine term and its guard on the load's states,
    the inverters' current their sum; ``[]`` for a linear load."""
    out = []
    m = kind.n
    for A1, _, F1, c1, d in plant_mod.pieces(kind, _lumped(per, load_values)):
        if np.any(F1[..., 1] != 0):
            raise ValueError(f"the {kind.name} load's mode drives the inverter's inductor "
                             "(F[1] != 0): not a load across the node")
        circ = _on_node(kind, A1, per)
        n = circ.A.shape[-1]
        F = np.zeros(circ.A.shape[:-1])
        c = np.zeros(np.shape(c1)[:-1] + (n,))
        F[..., :m], c[..., :m] = F1, c1
        for r in circ.rows["iL"][1:]:  # (a guard reading the inverters' current: their sum)
            c[..., r] = c1[..., 1]
        out.append((circ.A, circ.B, F, c, d))
    return out


def _with_lines(kind, L, C, V_DC, r_L, load_values, line) -> Circuit:
    N = L.shape[-1]
    S = L.shape[:-1]
    if kind.lines is None:
        raise ValueError(f"the {kind.name} load type has no circuit with lines (Load.lines)")
    rlc = kind.lines == "node"
    rows = native_rows(kind, N, True)
    n = 1 + max(max(v) for v in rows.values() if v)
    Rl = np.asarray(line["R_line"], np.float64)
    Ll = np.asarray(line["L_line"], np.float64)
    R = np.asarray(load_values["R"], np.float64)
    A = np.zeros(S + (n, n))
    B = np.zeros(S + (n, N))
    vC, iL, il = rows["v"], rows["iL"], rows["line"]
    for j in range(N):
        A[..., vC[j], iL[j]] = 1.0 / C[..., j]
        A[..., vC[j], il[j]] = -1.0 / C[..., j]
        A[..., iL[j], vC[j]] = -1.0 / L[..., j]
        A[..., iL[j], iL[j]] = -r_L[..., j] / L[..., j]
        B[..., iL[j], j] = V_DC[..., j] / (2.0 * L[..., j])
    # the lines: L_line,j i_j' = v_Cj - R_line,j i_j - v_o, with v_o the load's voltage
    F = np.zeros(S + (N, n))  # v_Cj - R_line,j i_j as rows of the state
    for j in range(N):
        F[..., j, vC[j]] = 1.0
        F[..., j, il[j]] = -Rl[..., j]
    v_load = np.zeros(S + (n,))
    state = None
    if rlc:  # the load's node: C_o v_o' = sum i - v_o / R - i_Lo, L_o i_Lo' = v_o
        vo, iLo = rows["vo"][0], rows["load"][0]
        C_o = np.asarray(load_values["C_o"], np.float64)
        for j in range(N):
            A[..., il[j], :] = F[..., j, :] / Ll[..., j, None]
            A[..., il[j], vo] -= 1.0 / Ll[..., j]
            A[..., vo, il[j]] = 1.0 / C_o
        A[..., vo, vo] = -1.0 / (R * C_o)
        A[..., vo, iLo] = -1.0 / C_o
        A[..., iLo, vo] = 1.0 / np.asarray(load_values["L_o"], np.float64)
        v_load[..., vo] = 1.0
        state = np.zeros(S + (n,))
        state[..., iLo] = 1.0
    else:  # v_o = R sum i (+ L_o sum i' for RL): (D + L_o 1 1^T) i' = F x - R 1 sum i
        Rsum = np.zeros(S + (n,))
        Rsum[..., il] = R[..., None]
        G = F - Rsum[..., None, :]
        M = np.zeros(S + (N, N))
        M[..., np.arange(N), np.arange(N)] = Ll
        L_o = (np.asarray(load_values["L_o"], np.float64) if "L_o" in kind.values
               else np.zeros(S))
        M = M + L_o[..., None, None]
        di = np.linalg.solve(M, G)  # i' as rows of the state
        A[..., il, :] = di
        v_load = Rsum + L_o[..., None] * di.sum(axis=-2)
        if kind.n > 2:  # (its one state is the lines' sum)
            state = np.zeros(S + (n,))
            state[..., il] = 1.0
    i_out = np.zeros(S + (N, n))
    for j in range(N):
        i_out[..., j, il[j]] = 1.0
    return Circuit(A, B, v_load, i_out, state, rows)


def circuit(n_inverters: int, *, L=450e-6, C=2.5e-3, V_DC=1200.0, r_L=0.0, load: str = "R",
            R=50.0, L_o=plant_mod.L_O_DEFAULT, C_o=plant_mod.C_O_DEFAULT, R_line=0.0,
            L_line=0.0) -> Circuit:
    """The :class:`Circuit` of ``n_inverters`` half-bridges (``A, B = circuit(...)`` works):
    ``L``, ``C``, ``V_DC``, ``r_L``, ``R_line``, ``L_line`` are one value for all or one per
    inverter; any line (R_line or L_line > 0) gives each inverter its own node and line,
    with L_line > 0 for every one."""
    N = int(n_inverters)
    if not 1 <= N <= MAX_INVERTERS:
        raise ValueError(f"n_inverters = {n_inverters} is out of range: 1 to {MAX_INVERTERS}")
    per = {k: _per_inverter(k, v, N) for k, v in
           (("L", L), ("C", C), ("V_DC", V_DC), ("r_L", r_L))}
    line = {k: _per_inverter(k, v, N) for k, v in (("R_line", R_line), ("L_line", L_line))}
    lines = bool(np.any(line["R_line"] > 0) or np.any(line["L_line"] > 0))
    if lines and not np.all(line["L_line"] > 0):
        raise ValueError("L_line: every inverter's line needs L_line > 0 when any has a line")
    kind = plant_mod.load_named(load)
    return equations(kind, per, {"R": np.asarray(R, np.float64),
                                 "L_o": np.asarray(L_o, np.float64),
                                 "C_o": np.asarray(C_o, np.float64)},
                     line if lines else None)


def regulator(circ: Circuit, omega, shares=None
              ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Solve Pi S = A Pi + B Gamma with the load's voltage on the reference (v_load Pi =
    [1, 0]) and the sharing conditions, for a batch (``circ`` over ``S``, omega ``S``,
    shares ``S + (N,)`` or None: equal): ``(Pi S + (n, 2), Gamma S + (N, 2), solvable S)``.

    Inverter j is to feed its own capacitor and the share s_j of the rest: its output
    current (``circ.i_out[j]``: i_Lj - C_j v_C' on one node, its line's current with lines)
    is s_j of the inverters' sum.
    """
    A, B = circ.A, circ.B
    n, N = B.shape[-2:]
    S = np.broadcast_shapes(A.shape[:-2], B.shape[:-2], np.shape(omega))
    s = np.full(S + (N,), 1.0 / N) if shares is None else np.broadcast_to(
        np.asarray(shares, np.float64), S + (N,))
    if not np.all(s > 0) or np.any(np.abs(s.sum(axis=-1) - 1.0) > 1e-12):
        raise ValueError(f"shares: {N} positive values summing to 1")
    w = np.broadcast_to(np.asarray(omega, np.float64), S)[..., None, None]
    m = 2 * n + 2 * N  # unknowns: Pi's columns p1, p2, then Gamma's columns g1, g2
    M = np.zeros(S + (m, m))
    rhs = np.zeros(S + (m,))
    eye = np.eye(n)
    # Pi S = A Pi + B Gamma with S = [[0, w], [-w, 0]]: column 1  -w p2 = A p1 + B g1,
    # column 2  w p1 = A p2 + B g2
    M[..., :n, :n] = A
    M[..., :n, n:2 * n] = w * eye
    M[..., :n, 2 * n:2 * n + N] = B
    M[..., n:2 * n, :n] = -w * eye
    M[..., n:2 * n, n:2 * n] = A
    M[..., n:2 * n, 2 * n + N:] = B
    r = 2 * n
    v_load = np.broadcast_to(circ.v_load, S + (n,))
    M[..., r, :n] = v_load  # the load's voltage = z1
    rhs[..., r] = 1.0
    M[..., r + 1, n:2 * n] = v_load
    r += 2
    i_out = np.broadcast_to(circ.i_out, S + (N, n))
    total = i_out.sum(axis=-2)
    for j in range(N - 1):  # i_oj = s_j sum_k i_ok, both columns
        row = i_out[..., j, :] - s[..., j, None] * total
        for c in range(2):
            M[..., r, c * n:c * n + n] = row
            r += 1
    y, ok = theory.solve_linear(M, rhs)
    Pi = np.stack([y[..., :n], y[..., n:2 * n]], axis=-1)
    Gamma = np.stack([y[..., 2 * n:2 * n + N], y[..., 2 * n + N:]], axis=-1)
    return Pi, Gamma, np.asarray(ok)


@dataclass(frozen=True)
class Centralised:
    """The centralised law's theory for one set of parallel inverters."""

    A: np.ndarray
    B: np.ndarray
    Pi: np.ndarray  # (n, 2)
    Gamma: np.ndarray  # (N, 2)
    P: np.ndarray  # (n, n)
    margins: np.ndarray  # (N,): V_m ||Gamma_j||
    status: int  # Status

    @property
    def predicted_stable(self) -> bool:
        """V_m ||Gamma_j|| < 1 for every inverter (False where the theory does not apply)."""
        return self.status == Status.OK and bool(np.all(self.margins < 1.0))


def solve(n_inverters: int, *, V_m=177.0, omega=2 * np.pi * 60.0, alpha=1.0, shares=None,
          **circuit_values) -> Centralised:
    """The centralised law's regulator, P and margins (``circuit_values``: :func:`circuit`)."""
    circ = circuit(n_inverters, **circuit_values)
    sol = _centralised(circ, omega, alpha, shares)
    return Centralised(circ.A, circ.B, sol.Pi, sol.Gamma, sol.P,
                       float(V_m) * np.linalg.norm(sol.Gamma, axis=-1), int(sol.status))


# -- a batch's inverters: values, the plant and the laws' gains ------------------------------

def values(p, name: str, N: int) -> np.ndarray:
    """Inverter values of flat parameters ``p``: ``name`` (L, C, V_DC, r_L, share, R_line,
    L_line, and the droop's k_p, k_q, P_star, Q_star) of the first ``N`` inverters, shape
    ``(n_systems, N)``."""
    first = (p.parallel if name in ("share", "R_line", "L_line")
             else p.droop if name in PER_INVERTER_DROOP else p.plant)
    cols = [np.asarray(getattr(first, name), np.float64)]
    cols += [np.asarray(getattr(p.parallel, f"{name}_{q}"), np.float64) for q in range(1, N)]
    return np.stack(cols, axis=-1)


def present(p, name: str, N: np.ndarray, width: int) -> np.ndarray:
    """:func:`values` of ``width`` inverters for every system, 0 where a system has fewer
    (``N`` inverters per system)."""
    return np.where(np.arange(width) < N[:, None], values(p, name, width), 0.0)


def shares(p, N, width: int | None = None) -> np.ndarray:
    """The intended shares of each system's ``N`` inverters (one count, or one per system):
    their weights over the sum, shape ``(n_systems, width)`` (default the largest N; 0 for
    inverters a system does not have)."""
    N = np.broadcast_to(np.asarray(N, np.int64), (int(np.size(p.run.f_s)),))
    w = present(p, "share", N, int(N.max()) if width is None else width)
    return w / w.sum(axis=-1, keepdims=True)


def has_lines(p) -> np.ndarray:
    """Per system of flat parameters ``p``: whether any of its inverters has a line
    impedance (R_line or L_line > 0)."""
    if p.parallel is None:
        return np.zeros(int(np.size(p.run.f_s)), bool)
    N = counts(p)
    width = int(N.max())
    return np.any((present(p, "R_line", N, width) > 0)
                  | (present(p, "L_line", N, width) > 0), axis=-1)


def check_lines(p) -> None:
    """A line needs inductance: where any inverter of a system has a line, every one of its
    inverters needs L_line > 0 (ParameterError, one line, otherwise)."""

    lines = has_lines(p)
    N = counts(p)
    L_line = values(p, "L_line", int(N.max()))
    for q in range(L_line.shape[-1]):
        if np.any(lines & (N > q) & (L_line[:, q] <= 0)):
            name = "L_line" if q == 0 else f"L_line.{q}"
            raise ParameterError(f"{name} = 0 is out of range where a line impedance is given: "
                                 f"every inverter's line needs {name} > 0 H (a line without "
                                 "inductance is not modelled)")
    for load, idx in plant_mod.groups(p.plant.load):
        at = lines[idx]
        if not np.any(at):
            continue
        if load.lines is None:
            raise ParameterError(f"load = {load.name} is out of range with a line impedance: "
                                 "this load type has no circuit with lines (R_line and "
                                 "L_line must be 0)")
        for name in load.initial if load.lines == "series" else ():
            if np.any(at & (np.asarray(getattr(p.run, name))[idx] != 0)):
                raise ParameterError(f"{name} is out of range with lines and the {load.name} "
                                     "load: the load's current is the lines', which start at "
                                     f"0 A ({name} must be 0)")


def counts(p) -> np.ndarray:
    """Inverters per system of flat parameters ``p`` (1 without the parallel record)."""
    n = int(np.size(p.run.f_s))
    if p.parallel is None:
        return np.ones(n, np.int64)
    return np.broadcast_to(np.asarray(p.parallel.n_inverters), (n,)).astype(np.int64)


@dataclass(frozen=True)
class Design:
    """The plant and the controllers of a group of systems with the same load type and N
    (arrays over the group's systems ``S``, in the state order of :func:`current_row`)."""

    circuit: Circuit  # the plant
    g: np.ndarray  # S + (N, n): inverter q's sigma_q = g_q x - h_q z
    h: np.ndarray  # S + (N, 2)
    pi_iL: np.ndarray  # S + (2,): the first inverter's i_L row of its model's Pi
    Pi: np.ndarray  # S + (n, 2): the whole circuit's, on the controller's model (shares s)
    model_status: np.ndarray  # S: whether every controller exists
    margin: np.ndarray  # S: max_q V_m ||Gamma_q|| of the plant (centralised), else NaN
    theory_status: np.ndarray  # S
    #: a piecewise-linear load's modes after mode 0 (:func:`pieces`; [] for a linear load)
    pieces: list = dataclasses.field(default_factory=list)
    #: the centralised law's P of the model's whole circuit S + (n, n) and its Gamma
    #: S + (N, 2) (NaN under the decentralised law; the model's rows)
    P: np.ndarray | None = None
    Gamma: np.ndarray | None = None


def design(p, kind, N: int, lines: bool = False) -> Design:
    """The plant and the inverters' laws of flat parameters ``p`` (every system of type
    ``kind`` with ``N`` inverters, all with lines or all without).

    Centralised: one P for the controller's model of the whole circuit (its load from
    R_hat, L_o_hat, C_o_hat; the lines as they are), g_q = (B^T P)_q and h_q = g_q Pi with
    the load's voltage on the reference and the intended shares (:func:`regulator`); the
    margin is Theorem 1's for the plant (:func:`solve`).  Decentralised: inverter q's
    model is one half-bridge with its own filter and the load scaled to its share s_q (an
    impedance Z / s_q: R / s_q, L_o / s_q, C_o s_q; it does not know its line), its law
    that model's B^T P e on its own v_C and i_L and on its share s_q of the load's own state
    (RL: i_o, RLC: i_Lo; as one half-bridge's law measures it), so N equal inverters on
    Z / N are each one inverter on Z; no theorem covers it (theory status "not covered").
    """
    per = {k: values(p, k, N) for k in ("L", "C", "V_DC", "r_L")}
    line = {k: values(p, k, N) for k in ("R_line", "L_line")} if lines else None
    s = shares(p, N)
    omega = np.asarray(p.reference.omega, np.float64)
    alpha = np.asarray(p.controller.alpha, np.float64)
    V_m = np.asarray(p.reference.V_m, np.float64)
    plant_load = circuit_values(p, slice(None), hat=False)
    hat_load = circuit_values(p, slice(None), hat=True)
    circ = equations(kind, per, plant_load, line)
    A = circ.A
    S = A.shape[:-2]
    n = A.shape[-1]
    rows = circ.rows
    central = np.asarray(p.parallel.coordination) == 1
    g = np.zeros(S + (N, n))
    h = np.zeros(S + (N, 2))
    pi_iL = np.zeros(S + (2,))
    model_status = np.zeros(S, np.int8)
    # the centralised law: the theorem for the whole circuit of the controller's model
    # (a load Theorem 1 does not cover: its linear model's, whose states are the plant's
    # v_C and inverter currents)
    mk = kind.model_load
    model = equations(mk, per, hat_load, line)
    at = _model_rows(model.rows, rows, kind.covered)
    sol_h = _centralised(model, omega, alpha, s)
    same = not kind.covered or np.all(model.A == A)
    sol = sol_h if same else _centralised(circ, omega, alpha, s)
    gc = np.einsum("...nq,...nm->...qm", model.B, sol_h.P)
    g[..., at] = np.where(central[..., None, None], gc, 0.0)
    h[central] = np.einsum("...qn,...nc->...qc", gc, sol_h.Pi)[central]
    pi_iL[central] = sol_h.Pi[central, 1, :]
    model_status[central] = sol_h.status[central]
    margin = np.where(central & (sol.status == Status.OK) & kind.covered,
                      V_m * np.max(np.linalg.norm(sol.Gamma, axis=-1), axis=-1), np.nan)
    theory_status = np.where(central, sol.status, Status.NOT_COVERED).astype(np.int8)
    if not kind.covered:  # (no theorem for a nonlinear load, nor one with sources)
        theory_status[:] = Status.NONLINEAR
    # the decentralised law: each inverter a half-bridge carrying its share
    dec = ~central
    if np.any(dec):
        for q in range(N):
            sq = s[..., q]
            model_values = {"R": hat_load["R"] / sq, "L": per["L"][..., q],
                            "C": per["C"][..., q], "V_DC": per["V_DC"][..., q],
                            "L_o": hat_load["L_o"] / sq, "C_o": hat_load["C_o"] * sq,
                            "r_L": per["r_L"][..., q]}
            Aq, Bq = plant_mod.circuit(mk, model_values)
            one = theory.solve(Aq, Bq, omega, alpha)
            gg, hh = one.gains(Bq)
            g[dec, q, rows["v"][q]] = gg[dec, 0]
            g[dec, q, rows["iL"][q]] = gg[dec, 1]
            if model.load_state is not None:  # its share of the load's own state
                g[dec, q] += (gg[dec, 2] * sq[dec])[:, None] * circ.load_state[dec]
            h[dec, q] = hh[dec]
            if q == 0:
                pi_iL[dec] = one.Pi[dec, 1, :]
            model_status[dec] = np.where(model_status[dec] != Status.OK, model_status[dec],
                                         one.status[dec])
    # the whole circuit's steady state on the model (a reference start; it needs no P, so
    # not a Hurwitz model either: NaN only where the regulator equations are singular)
    Pi_m, _, solvable = regulator(model, omega, s)
    Pi_model = np.zeros(S + (n, 2))  # (a load's states its model lacks start at 0)
    Pi_model[..., at, :] = Pi_m
    Pi_model = np.where(solvable[..., None, None], Pi_model, np.nan)
    modes = pieces(kind, per, plant_load) if line is None else []
    P = np.where(central[..., None, None], sol_h.P, np.nan)
    Gamma = np.where(central[..., None, None], sol_h.Gamma, np.nan)
    return Design(circ, g, h, pi_iL, Pi_model, model_status, margin, theory_status, modes,
                  P, Gamma)


def _model_rows(model: dict[str, list[int]], plant: dict[str, list[int]],
                same_type: bool) -> np.ndarray:
    """Where each state of the controller's model's circuit (its :func:`native_rows`) is in
    the plant's: the same rows for the same load type; for a load run on a model (of a
    type without states of its own, R) its capacitor voltages and inverter currents."""
    if same_type:
        return np.arange(1 + max(max(v) for v in plant.values() if v))
    if model["load"] or model["vo"] != [0] or model["line"]:
        raise ValueError("a load's model has states the plant does not share")
    at = np.zeros(1 + max(max(v) for v in model.values() if v), np.int64)
    for key in ("v", "iL"):
        at[model[key]] = plant[key]
    return at


def is_parallel(p) -> bool:
    """Whether one system of flat parameters ``p`` is a parallel circuit (n_inverters >= 2
    or a line)."""
    return p.parallel is not None and bool(counts(p)[0] > 1 or has_lines(p)[0])


def centralised_model(p) -> tuple[np.ndarray, np.ndarray | None, dict[str, Any]]:
    """The centralised law's model of one parallel system (flat ``p``, one system): its A
    (the controller's load, the filters and lines as they are), P where the theorem
    applies (else None) and what to show of it (the certificate's parameters, with
    each inverter's margin V_m ||Gamma_j|| of the model)."""

    N = int(counts(p)[0])
    lines = bool(has_lines(p)[0])
    kind = plant_mod.LOADS[int(np.asarray(p.plant.load).reshape(-1)[0])]
    per = {k: values(p, k, N) for k in ("L", "C", "V_DC", "r_L")}
    line = {k: values(p, k, N) for k in ("R_line", "L_line")} if lines else None
    hat = {k: np.asarray(getattr(p.controller, f"{k}_hat"), np.float64)
           for k in ("R", "L_o", "C_o")}
    model = equations(kind.model_load, per, hat, line)  # (a nonlinear load's: its model's)
    sol = _centralised(model, np.asarray(p.reference.omega, np.float64),
                       np.asarray(p.controller.alpha, np.float64), shares(p, N))
    ok = sol.status[0] == Status.OK
    V_m = float(np.asarray(p.reference.V_m).reshape(-1)[0])
    shown: dict[str, Any] = {"load": kind.name, "n_inverters": float(N),
                             "R_hat": float(hat["R"][0]),
                             "alpha": float(np.asarray(p.controller.alpha).reshape(-1)[0])}
    if ok:
        for q, m in enumerate(V_m * np.linalg.norm(sol.Gamma[0], axis=-1)):
            shown[f"margin.{q}" if q else "margin"] = float(m)
    return model.A[0], (sol.P[0] if ok else None), shown


def output_impedance(p, N: int) -> np.ndarray:
    """Each decentralised law's output impedance at the reference frequency, shape
    ``(n_systems, N)`` (complex ohms; flat parameters ``p``, the R load).

    Sliding on sigma = g_v e_v + g_i e_i = 0, where its model expects the output current
    i_o,ref (its share of the load's) and e_i = C e_v' + (i_o - i_o,ref): a deviation dI of
    the output current moves its capacitor voltage by E_v = -Z_o dI with

        Z_o = rho / (1 + j omega C rho),   rho = g_i / g_v,

    which for Table I's values is nearly 1 / (j omega C): capacitive.  So the power two
    inverters exchange through their output impedances falls as the leading one's phase
    rises, the opposite of an inductive line: the conventional P-omega droop drives them
    apart, the reversed one (k_p < 0) synchronises them, and a line makes the coupling
    inductive where omega L_line > -Im Z_o (:func:`critical_line_inductance`)."""

    d = design(p, plant_mod.LOADS[0], N)
    rows = d.circuit.rows
    omega = np.asarray(p.reference.omega, np.float64)[:, None]
    q = np.arange(N)
    g_v = d.g[:, q, np.asarray(rows["v"])]
    g_i = d.g[:, q, np.asarray(rows["iL"])]
    rho = g_i / g_v
    return rho / (1.0 + 1j * omega * values(p, "C", N) * rho)


def critical_line_inductance(p, N: int) -> np.ndarray:
    """The line inductance above which each inverter's output is inductive at the reference
    frequency, -Im(Z_o) / omega (:func:`output_impedance`), shape ``(n_systems, N)``."""
    omega = np.asarray(p.reference.omega, np.float64)[:, None]
    return -output_impedance(p, N).imag / omega


def _centralised(circ: Circuit, omega, alpha, s) -> theory.Solution:
    """Theorem 1 for the whole circuit, batched: Pi, Gamma (S + (N, 2)), P, status."""
    A = circ.A
    n = A.shape[-1]
    stable = theory.hurwitz(A)
    A_ok = np.where(stable[..., None, None], A, -np.eye(n))
    Pi, Gamma, solvable = regulator(dataclasses.replace(circ, A=A_ok), omega, s)
    P = theory.lyapunov(A_ok, alpha)
    status = np.where(~stable, Status.NOT_HURWITZ,
                      np.where(~solvable, Status.REGULATOR_SINGULAR, Status.OK)).astype(np.int8)
    bad = status != Status.OK
    return theory.Solution(Pi=np.where(bad[..., None, None], np.nan, Pi),
                           Gamma=np.where(bad[..., None, None], np.nan, Gamma),
                           P=np.where(bad[..., None, None], np.nan, P), status=status)


def circuit_values(p: Params, idx, hat: bool) -> dict[str, np.ndarray]:
    """The circuit values (:data:`hybrid_inverter.model.plant.VALUES`) of systems ``idx`` of flat
    parameters: the plant's, or with ``hat`` the controller's model (R_hat for R, ...)."""
    pl, ctl = p.plant, p.controller
    out = {}
    for name in plant_mod.VALUES:
        src = getattr(ctl, MODEL_NAME[name]) if hat and name in MODEL_NAME else getattr(pl, name)
        out[name] = np.asarray(src)[idx]
    V_m, omega = np.asarray(p.reference.V_m)[idx], np.asarray(p.reference.omega)[idx]
    out["omega"] = omega  # (a load with sources at harmonics of the reference reads it)
    out["dt"] = 1.0 / np.asarray(p.run.f_s, np.float64)[idx]  # (a guard may look ahead)
    for load in plant_mod.LOADS:  # values left to a load's sizing rule (given as 0)
        if load.sizing is not None:
            out = load.sizing(out, V_m, omega)
    return out


def model_is_plant(p: Params) -> np.ndarray:
    """Per system of flat parameters: whether every value of the controller's model is the
    plant's (R_hat = R, L_hat = L, ...)."""
    same = np.ones(np.shape(p.run.f_s), bool)
    for name, hat in MODEL_NAME.items():
        same &= np.asarray(getattr(p.controller, hat)) == np.asarray(getattr(p.plant, name))
    return same


def plant_margin(p: Params, V_m, omega) -> tuple[np.ndarray, np.ndarray]:
    """Theorem 1 for the plants of flat ``p`` at amplitude ``V_m`` and frequency ``omega``:
    the margin and the theory's status (margin inf where V_m or omega is not finite: the
    droop's settled operating point where there is none)."""
    margin = np.full(V_m.shape, np.inf)
    status = np.zeros(V_m.shape, np.int8)
    there = np.isfinite(V_m) & np.isfinite(omega)
    for load, idx in plant_mod.groups(p.plant.load):
        idx = idx[there[idx]]
        if not load.covered:  # no theorem for a nonlinear load
            margin[idx], status[idx] = np.nan, Status.NONLINEAR
        elif idx.size:
            A, B = plant_mod.circuit(load, circuit_values(p, idx, hat=False))
            sol = theory.solve(A, B, omega[idx])
            margin[idx] = sol.margin(V_m[idx])
            status[idx] = sol.status
    return margin, status

"""Parallel half-bridges on one load: the circuit and the centralised law's theory.

N inverters, each with its own filter inductor L_j (resistance r_L,j) and DC supply V_DC,j,
feed one node: their filter capacitors C_j are in parallel there (no line impedance), and
the load of any load type (:mod:`hybrid_inverter.plant`) sits across the node:

    (sum_j C_j) v' = sum_j i_Lj - i_load          L_j i_Lj' = (V_DC,j / 2) u_j - v - r_L,j i_Lj

State order: v_C, i_L1 .. i_LN, then the load's own state (RL: i_o; RLC: i_Lo, with C_o
joining the node's capacitance).  B is n x N (column j drives inverter j's inductor).

The regulator equations (DESIGN.md 5.5) Pi S = A Pi + B Gamma, with Gamma N x 2, need N - 1
conditions besides v_C = z1: the intended sharing.  Inverter j carries the share s_j of the
inductor currents' sum (default equal shares, 1 / N each):

    Pi[i_Lj] = s_j sum_k Pi[i_Lk]      (j = 1 .. N - 1; the shares sum to 1)

With P from A^T P + P A = -alpha I and e = x - Pi z, the centralised law u_j = -sign((B^T P
e)_j) gives V' <= -alpha |e|^2 - 2 sum_j |(B^T P e)_j| (1 - V_m ||Gamma_j||): it tracks when
V_m ||Gamma_j|| < 1 for every j (:func:`solve`), certified by cvxpy as for one inverter
(:func:`certify`).  A must be Hurwitz: with N >= 2 bridges whose inductors are all lossless
(r_L = 0) a current circulating between them is undamped (L_1 i_1' - L_2 i_2' depends on
the inputs only), A has an eigenvalue at 0 and the theorem does not apply (status "not
Hurwitz"); any r_L > 0 in all but one inverter damps it.  Each u_j needs the whole error
e; the decentralised law (each inverter on its own measurements) is not covered by this
argument.

This module is the theory only: the simulator's step drives one bridge (issue 16 builds
the N-bridge step on it).  Everything is NumPy, for one system at a time.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from . import plant as plant_mod
from . import theory
from .status import Status

__all__ = ["circuit", "regulator", "Centralised", "solve", "certify"]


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


def circuit(n_inverters: int, *, L=450e-6, C=2.5e-3, V_DC=1200.0, r_L=0.0, load: str = "R",
            R=50.0, L_o=plant_mod.L_O_DEFAULT, C_o=plant_mod.C_O_DEFAULT
            ) -> tuple[np.ndarray, np.ndarray]:
    """``(A, B)`` of ``n_inverters`` half-bridges on one node (see the module's docstring).

    ``L``, ``C``, ``V_DC``, ``r_L`` are one value for all or one per inverter.
    """
    N = int(n_inverters)
    if not 1 <= N <= 8:
        raise ValueError(f"n_inverters = {n_inverters} is out of range: 1 to 8")
    L, C, V_DC, r_L = (_per_inverter(k, v, N) for k, v in
                       (("L", L), ("C", C), ("V_DC", V_DC), ("r_L", r_L)))
    kind = plant_mod.LOADS[plant_mod.LOAD_NAMES.index(load)]
    # the load's equations with one lumped inverter give the node's and the load's rows
    one = {"R": R, "L": 1.0, "C": float(C.sum()), "V_DC": 2.0, "L_o": L_o, "C_o": C_o,
           "r_L": 0.0}
    A1, _ = plant_mod.circuit(kind, {k: np.asarray(v, np.float64) for k, v in one.items()})
    extra = kind.n - 2  # the load's own states
    n = 1 + N + extra
    A = np.zeros((n, n))
    B = np.zeros((n, N))
    C_node = 1.0 / A1[0, 1]  # the node's capacitance (with C_o for RLC)
    A[0, 0] = A1[0, 0]
    A[0, 1:1 + N] = 1.0 / C_node
    for j in range(N):
        A[1 + j, 0] = -1.0 / L[j]
        A[1 + j, 1 + j] = -r_L[j] / L[j]
        B[1 + j, j] = V_DC[j] / (2.0 * L[j])
    if extra:
        A[0, 1 + N:] = A1[0, 2:]
        A[1 + N:, 0] = A1[2:, 0]
        A[1 + N:, 1 + N:] = A1[2:, 2:]
    return A, B


def regulator(A: np.ndarray, B: np.ndarray, omega: float, shares: Sequence[float] | None = None
              ) -> tuple[np.ndarray, np.ndarray, bool]:
    """Solve Pi S = A Pi + B Gamma with Pi[0] = [1, 0] and the sharing conditions:
    ``(Pi (n x 2), Gamma (N x 2), solvable)``."""
    A = np.asarray(A, np.float64)
    B = np.asarray(B, np.float64)
    n, N = B.shape
    s = np.full(N, 1.0 / N) if shares is None else np.asarray(shares, np.float64)
    if s.shape != (N,) or not np.all(s > 0) or abs(s.sum() - 1.0) > 1e-12:
        raise ValueError(f"shares: {N} positive values summing to 1")
    w = float(omega)
    m = 2 * n + 2 * N  # unknowns: Pi's columns p1, p2, then Gamma's columns g1, g2
    M = np.zeros((m, m))
    rhs = np.zeros(m)
    eye = np.eye(n)
    # Pi S = A Pi + B Gamma with S = [[0, w], [-w, 0]]: column 1  -w p2 = A p1 + B g1,
    # column 2  w p1 = A p2 + B g2
    M[:n, :n] = A
    M[:n, n:2 * n] = w * eye
    M[:n, 2 * n:2 * n + N] = B
    M[n:2 * n, :n] = -w * eye
    M[n:2 * n, n:2 * n] = A
    M[n:2 * n, 2 * n + N:] = B
    r = 2 * n
    M[r, 0], rhs[r] = 1.0, 1.0  # v_C = z1
    M[r + 1, n] = 1.0
    r += 2
    for j in range(N - 1):  # i_Lj = s_j sum_k i_Lk, both columns
        for c in range(2):
            row = M[r]
            row[c * n + 1:c * n + 1 + N] -= s[j]
            row[c * n + 1 + j] += 1.0
            r += 1
    y, ok = theory.solve_linear(M, rhs)
    Pi = np.stack([y[:n], y[n:2 * n]], axis=-1)
    Gamma = np.stack([y[2 * n:2 * n + N], y[2 * n + N:]], axis=-1)
    return Pi, Gamma, bool(ok)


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
    A, B = circuit(n_inverters, **circuit_values)
    n, N = B.shape
    if not theory.hurwitz(A):
        nan = np.full((N,), np.nan)
        return Centralised(A, B, np.full((n, 2), np.nan), np.full((N, 2), np.nan),
                           np.full((n, n), np.nan), nan, int(Status.NOT_HURWITZ))
    Pi, Gamma, ok = regulator(A, B, omega, shares)
    P = theory.lyapunov(A, alpha)
    status = Status.OK if ok else Status.REGULATOR_SINGULAR
    return Centralised(A, B, Pi, Gamma, P, float(V_m) * np.linalg.norm(Gamma, axis=-1),
                       int(status))


def certify(sol: Centralised, alpha=1.0, **kw):
    """Certify the centralised law's P with cvxpy (:class:`~hybrid_inverter.certify.
    LyapunovSDP` on the N-inverter A): a :class:`~hybrid_inverter.certify.CertificateResult`."""
    from .certify import LyapunovSDP

    P0 = sol.P if sol.status == Status.OK else None
    return LyapunovSDP(**kw).solve_matrix(sol.A, alpha, P0,
                                          {"n_inverters": int(sol.B.shape[1])})

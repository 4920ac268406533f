"""Theorem 1 for any linear plant: regulator equations, Lyapunov P, margin, applicability.

For x' = A x + B u (u in {-1, +1}), output v_C = x_1 and the reference z' = S z with
S = [[0, omega], [-omega, 0]], z(0) = [0, V_m] (DESIGN.md 5.1):

* the regulator (Francis) equations Pi S = A Pi + B Gamma with first row of Pi = [1, 0]
  (2n + 2 linear equations; singular when the plant has a transmission zero at +/- j omega)
  give the reference state x_ref = Pi z and the input it needs, Gamma z;
* if A is Hurwitz, A^T P + P A = -alpha I has a solution P > 0, and with e = x - Pi z the law
  u = -sign(B^T P e) tracks whenever V_m ||Gamma||_2 < 1, the predicted margin.

Where A is not Hurwitz or the regulator equations are singular there is no controller: the
point gets that :class:`~hybrid_inverter.util.status.Status` and NaN for every derived number,
never an exception in a batch.  The paper's closed forms
(:mod:`hybrid_inverter.model.closed_form`) are
the n = 2 case; tests check the two against each other.

Everything is NumPy, batched over a leading shape ``S``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..util.status import Status

__all__ = ["Solution", "solve", "regulator", "regulator_sampled", "sampling_error",
           "mismatch", "clipping_loss", "lyapunov", "hurwitz", "solve_linear"]

#: Condition number above which the regulator equations count as singular.
COND_MAX = 1e12


@dataclass(frozen=True)
class Solution:
    """Theory of a batch of plants (leading shape ``S``); NaN where ``status`` is not OK."""

    Pi: np.ndarray  # S + (n, 2)
    Gamma: np.ndarray  # S + (2,)
    P: np.ndarray  # S + (n, n)
    status: np.ndarray  # S, int8 (Status)

    def gains(self, B: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The switching function sigma = g x - h z: ``g = B^T P`` and ``h = g Pi``."""
        g = np.einsum("...i,...ij->...j", B, self.P)
        return g, np.einsum("...i,...ij->...j", g, self.Pi)

    def margin(self, V_m) -> np.ndarray:
        """V_m ||Gamma||_2 (NaN where the theory does not apply)."""
        return np.asarray(V_m, np.float64) * np.linalg.norm(self.Gamma, axis=-1)


def hurwitz(A: np.ndarray) -> np.ndarray:
    """Whether every eigenvalue of A has a negative real part, shape ``S``."""
    A = np.asarray(A, np.float64)
    ok = np.all(np.isfinite(A), axis=(-2, -1))
    eig = np.linalg.eigvals(np.where(ok[..., None, None], A, -np.eye(A.shape[-1])))
    return ok & np.all(eig.real < 0.0, axis=-1)


def regulator(A: np.ndarray, B: np.ndarray, omega) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Solve Pi S = A Pi + B Gamma, Pi[0] = [1, 0]: ``(Pi, Gamma, solvable)``.

    Unknowns: the columns p1, p2 of Pi and Gamma = [g1, g2]; with S's entries the equations
    are A p1 + omega p2 + B g1 = 0, A p2 - omega p1 + B g2 = 0, p1[0] = 1, p2[0] = 0.
    """
    w = np.asarray(omega, np.float64)
    zero = np.zeros_like(w)
    return _regulator(A, B, zero, w, -w, zero)


def regulator_sampled(A_d, B_d, c, s) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The sampled-data regulator equations Pi_d S_d = A_d Pi_d + B_d Gamma_d, Pi_d[0] =
    [1, 0], with the exact ZOH map (A_d, B_d) and the reference's one-step rotation
    S_d = [[c, s], [-s, c]] (DESIGN.md 5.4): ``(Pi_d, Gamma_d, solvable)``.

    Then e_k = x_k - Pi_d z_k obeys e_{k+1} = A_d e_k + B_d (u_k - Gamma_d z_k) exactly, so
    the sampled law can follow the reference only if the input it needs, Gamma_d z_k, stays
    inside [-1, 1]: V_m ||Gamma_d|| < 1.  Gamma_d -> Gamma as the sampling period -> 0.
    """
    c = np.asarray(c, np.float64)
    s = np.asarray(s, np.float64)
    return _regulator(A_d, B_d, c, s, -s, c)


def _regulator(A, B, s00, s01, s10, s11):
    """Pi S = A Pi + B Gamma with S = [[s00, s01], [s10, s11]], Pi[0] = [1, 0]."""
    A = np.asarray(A, np.float64)
    n = A.shape[-1]
    shape = np.broadcast_shapes(A.shape[:-2], np.shape(B)[:-1], np.shape(s00))
    A = np.broadcast_to(A, shape + (n, n))
    B = np.broadcast_to(np.asarray(B, np.float64), shape + (n,))
    S = [np.broadcast_to(np.asarray(x, np.float64), shape)[..., None, None]
         for x in (s00, s01, s10, s11)]
    eye = np.eye(n)
    m = 2 * n + 2
    M = np.zeros(shape + (m, m))
    # column 1 of Pi S - A Pi - B Gamma: p1 s00 + p2 s10 - A p1 - B g1 = 0, column 2 alike
    M[..., :n, :n] = A - S[0] * eye
    M[..., :n, n:2 * n] = -S[2] * eye
    M[..., :n, 2 * n] = B
    M[..., n:2 * n, :n] = -S[1] * eye
    M[..., n:2 * n, n:2 * n] = A - S[3] * eye
    M[..., n:2 * n, 2 * n + 1] = B
    M[..., 2 * n, 0] = 1.0
    M[..., 2 * n + 1, n] = 1.0
    rhs = np.zeros(shape + (m,))
    rhs[..., 2 * n] = 1.0
    y, ok = solve_linear(M, rhs)
    Pi = np.stack([y[..., :n], y[..., n:2 * n]], axis=-1)
    Pi[..., 0, :] = np.where(ok[..., None], [1.0, 0.0], np.nan)  # v_C = z1, exactly
    return Pi, y[..., 2 * n:], ok


def solve_linear(M: np.ndarray, rhs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Solve the batched square systems M y = rhs: ``(y, solvable)``, NaN where singular.

    Rows, then columns are equilibrated (B carries V_DC / 2L, about 1e6, A about 1e3)
    before the condition is judged against :data:`COND_MAX`: singular means singular, not
    badly scaled.
    """
    M = np.asarray(M, np.float64)
    m = M.shape[-1]
    finite = np.all(np.isfinite(M), axis=(-2, -1))
    M = np.where(finite[..., None, None], M, np.eye(m))
    rows = np.max(np.abs(M), axis=-1, keepdims=True)
    rows = np.where(rows > 0, rows, 1.0)
    M, rhs = M / rows, rhs / rows[..., 0]
    cols = np.max(np.abs(M), axis=-2, keepdims=True)
    cols = np.where(cols > 0, cols, 1.0)
    Ms = M / cols
    ok = finite & (np.linalg.cond(Ms) < COND_MAX)
    Ms = np.where(ok[..., None, None], Ms, np.eye(m))
    y = np.linalg.solve(Ms, rhs[..., None])[..., 0] / cols[..., 0, :]
    return np.where(ok[..., None], y, np.nan), ok


def lyapunov(A: np.ndarray, alpha) -> np.ndarray:
    """P with A^T P + P A = -alpha I (from its Kronecker form), for Hurwitz A, ``S + (n, n)``."""
    A = np.asarray(A, np.float64)
    n = A.shape[-1]
    eye = np.eye(n)
    At = np.swapaxes(A, -1, -2)
    # row-major vec: vec(A^T P) = (A^T kron I) vec P, vec(P A) = (I kron A^T) vec P
    K = (np.einsum("...ij,kl->...ikjl", At, eye)
         + np.einsum("ij,...kl->...ikjl", eye, At)).reshape(A.shape[:-2] + (n * n, n * n))
    rhs = np.broadcast_to(-np.asarray(alpha, np.float64)[..., None] * eye.reshape(-1),
                          A.shape[:-2] + (n * n,))
    P = np.linalg.solve(K, rhs[..., None])[..., 0].reshape(A.shape)
    return 0.5 * (P + np.swapaxes(P, -1, -2))


def solve(A: np.ndarray, B: np.ndarray, omega, alpha=1.0) -> Solution:
    """Pi, Gamma, P and the status of a batch of plants (see the module's docstring)."""
    A = np.asarray(A, np.float64)
    n = A.shape[-1]
    shape = np.broadcast_shapes(A.shape[:-2], np.shape(B)[:-1], np.shape(omega),
                                np.shape(alpha))
    A = np.broadcast_to(A, shape + (n, n))
    Pi, Gamma, solvable = regulator(A, B, omega)
    stable = hurwitz(A)
    P = lyapunov(np.where(stable[..., None, None], A, -np.eye(n)),
                 np.broadcast_to(np.asarray(alpha, np.float64), shape))
    status = np.where(~stable, Status.NOT_HURWITZ,
                      np.where(~solvable, Status.REGULATOR_SINGULAR, Status.OK)).astype(np.int8)
    bad = status != Status.OK
    P = np.where(bad[..., None, None], np.nan, P)
    Pi = np.where(bad[..., None, None], np.nan, Pi)
    Gamma = np.where(bad[..., None], np.nan, Gamma)
    return Solution(Pi=Pi, Gamma=Gamma, P=P, status=status)


def sampling_error(A, B, g, Gamma, omega, V_m, tau) -> np.ndarray:
    """The fundamental error a sampled (and delayed) law leaves, predicted (amplitude, V).

    A relay that reacts ``tau`` late chatters around its switching surface sigma = g e
    (g = B^T P, the controller's gains) asymmetrically: it overshoots by tau b (1 - u_eq)
    above the surface and by tau b (1 + u_eq) below it (b = g B, u_eq = Gamma z the input
    that holds the plant on its reference),
    so the surface it slides on on average is sigma = -tau b Gamma z, a sinusoid.  The error
    that slides on it solves, as phasors at omega, (j omega I - A) E = B U with
    g E = -tau b V_m (Gamma_1 + j Gamma_2): ``|E_1|`` is the predicted amplitude of the
    fundamental of v_C - v_C_ref.  For the sampled law tau = (delay + 1) / f_s (checked
    against the simulation in tests/test_verdict.py and the README).  NaN where any input is.
    """
    A = np.asarray(A, np.float64)
    n = A.shape[-1]
    B = np.asarray(B, np.float64)
    g = np.asarray(g, np.float64)
    b = np.einsum("...i,...i->...", g, B)
    Gamma = np.asarray(Gamma, np.float64)
    sigma = -np.asarray(tau) * b * np.asarray(V_m) * (Gamma[..., 0] + 1j * Gamma[..., 1])
    shape = np.broadcast_shapes(A.shape[:-2], np.shape(sigma))
    rhs = np.zeros(shape + (n + 1,), complex)
    rhs[..., n] = sigma
    y, finite = _sliding_phasors(A, B, g, omega, rhs)
    return np.where(finite, np.abs(y[..., 0]), np.nan)


def _sliding_phasors(A, B, g, omega, rhs):
    """Solve (j omega I - A) E - B U = rhs[:n], g E = rhs[n] for the phasors (E, U) of an
    error sliding on the surface g e = rhs[n] (the law's input U): ``(y, finite)`` with
    y = (E, U), zeros where any input is not finite (``finite`` False)."""
    n = A.shape[-1]
    shape = rhs.shape[:-1]
    M = np.zeros(shape + (n + 1, n + 1), complex)
    M[..., :n, :n] = 1j * np.asarray(omega)[..., None, None] * np.eye(n) - A
    M[..., :n, n] = -B
    M[..., n, :n] = g
    finite = np.all(np.isfinite(M), axis=(-2, -1)) & np.all(np.isfinite(rhs), axis=-1)
    M = np.where(finite[..., None, None], M, np.eye(n + 1))
    y = np.linalg.solve(M, np.where(finite[..., None], rhs, 0)[..., None])[..., 0]
    return y, finite


def mismatch(A, B, g, Pi, omega, V_m) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The ideal law on a plant (A, B) with the gains g = B^T P_hat and reference state
    Pi_hat of a controller model that is not the plant: ``(margin, offset, stable)``.

    With e = x - Pi_hat z the error obeys e' = A e + D z + B u, D = A Pi_hat - Pi_hat S:
    where the model is the plant, D z = -B Gamma z and the law tracks (Theorem 1); where it
    is not, D z has a part no input cancels, and the law holds the error on its surface
    g e = 0 at best.  Sliding there (the equivalent control), the error settles to a
    sinusoid; as phasors at omega (sin -> 1, cos -> j, as :func:`sampling_error`),
    (j omega I - A) E - B U = V_m (D_1 + j D_2) with g E = 0:

    * ``offset`` = |E_1|, the amplitude of v_C - v_C_ref that remains (0 for the plant);
    * ``margin`` = |U|, the amplitude of the input that holds the error there: the bridge
      supplies it only if it is < 1 (for the plant, V_m ||Gamma||: Theorem 1's margin);
    * ``stable``: whether the motion on the surface decays (the eigenvalues of Q A on
      g e = 0, Q = I - B g / (g B), have negative real parts).  Where P_hat certifies the
      plant (A^T P_hat + P_hat A < 0) it does; past that edge the error grows however
      small the offset (the paper's Fig. 4 (b) at 80 ohm).

    A prediction for f_s -> infinity (the sampled law adds :func:`sampling_error`'s
    chatter), checked against the simulation in tests/test_scenario.py.  NaN (and not
    stable) where any input is.
    """
    A = np.asarray(A, np.float64)
    n = A.shape[-1]
    B, g, Pi = (np.asarray(v, np.float64) for v in (B, g, Pi))
    w = np.asarray(omega, np.float64)
    shape = np.broadcast_shapes(A.shape[:-2], B.shape[:-1], g.shape[:-1], Pi.shape[:-2],
                                w.shape, np.shape(V_m))
    A = np.broadcast_to(A, shape + (n, n))
    B, g = np.broadcast_to(B, shape + (n,)), np.broadcast_to(g, shape + (n,))
    Pi = np.broadcast_to(Pi, shape + (n, 2))
    w = np.broadcast_to(w, shape)
    AP = np.einsum("...ij,...jk->...ik", A, Pi)
    D1 = AP[..., 0] + w[..., None] * Pi[..., 1]  # (Pi S)[:, 0] = -omega Pi[:, 1]
    D2 = AP[..., 1] - w[..., None] * Pi[..., 0]  # (Pi S)[:, 1] = omega Pi[:, 0]
    rhs = np.zeros(shape + (n + 1,), complex)
    rhs[..., :n] = np.asarray(V_m, np.float64)[..., None] * (D1 + 1j * D2)
    y, finite = _sliding_phasors(A, B, g, w, rhs)
    offset = np.where(finite, np.abs(y[..., 0]), np.nan)
    margin = np.where(finite, np.abs(y[..., n]), np.nan)
    # the motion on g e = 0: Q A restricted to the surface (an orthonormal basis N of it)
    gs = np.where(finite[..., None], g, 1.0)
    b = np.einsum("...i,...i->...", gs, np.where(finite[..., None], B, 1.0))
    Q = np.eye(n) - np.einsum("...i,...j->...ij", np.where(finite[..., None], B, 1.0),
                              gs) / np.where(b != 0, b, 1.0)[..., None, None]
    N = np.swapaxes(np.linalg.svd(gs[..., None, :])[2][..., 1:, :], -1, -2)
    As = np.einsum("...ji,...jk,...kl,...lm->...im", N, Q,
                   np.where(finite[..., None, None], A, 0.0), N)
    ok = np.all(np.isfinite(As), axis=(-2, -1))  # (an overflow in extreme circuits)
    As = np.where(ok[..., None, None], As, -np.eye(n - 1))
    stable = finite & ok & (b > 0) & np.all(np.linalg.eigvals(As).real < 0.0, axis=-1)
    return margin, offset, stable


def clipping_loss(margin) -> np.ndarray:
    """The fraction of the fundamental lost when the input the reference needs, M sin
    (M = V_m ||Gamma||), is clipped to [-1, 1]: 1 - F_1(M) / M with the clipped sine's
    fundamental F_1(M) = (2 M / pi) (asin(1/M) + sqrt(1 - 1/M^2) / M) for M > 1; 0 for
    M <= 1 (NaN stays NaN).  A lower bound of the output's loss: the loop may lose more."""
    M = np.asarray(margin, np.float64)
    with np.errstate(invalid="ignore", divide="ignore"):
        r = np.clip(1.0 / M, 0.0, 1.0)
        f1 = (2.0 / np.pi) * (np.arcsin(r) + r * np.sqrt(1.0 - r * r))  # F_1(M) / M
    return np.where(M > 1.0, 1.0 - f1, np.where(np.isnan(M), np.nan, 0.0))

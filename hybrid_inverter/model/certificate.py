"""A certified ultimate bound on the sampled law's error (DESIGN.md 5.7): a theorem.

Setting (one half-bridge, a linear load Theorem 1 covers, the controller's model the plant):
e = x - Pi z obeys e' = A e + B (u - w) exactly, with w = Gamma z, |w(t)| <= u_bar =
V_m ||Gamma|| < 1 (z rotates at amplitude V_m).  The law holds u over each sample interval
and takes it from sigma = K e, K = B^T P, sampled at most T seconds earlier:

    u(t) = -sgn(sigma(s)) for some s in [t - T, t],  or  |sigma(s)| < b for s in [t - T, t]

(T = (d + m) / f_s with a delay of d samples and a dwell of m (m = 1: none); b the
hysteresis band in sigma, 0 without).  Take W = e^T P e and Q = -(A^T P + P A).

**Theorem.**  With a = ||A||_2, phi = e^{aT} - 1 - aT and

    eps = ||K A|| phi / a,    c_0 = (1 + u_bar) (|K B| T + ||K A|| ||B|| phi / a^2),

for any lambda_1, lambda_2 > 0 let M = Q - (1 + u_bar)(T lambda_1 (KA)^T (KA) + eps lambda_2 I),
c = (1 + u_bar)(T / lambda_1 + eps / lambda_2 + 2 (c_0 + b)), and mu the least eigenvalue of M
relative to P (M >= mu P).  If mu > 0, every trajectory satisfies, for all t >= 0,

    W(t) <= gamma + (W(0) - gamma) e^{-mu t},    gamma = c / mu,
    |v_C(t) - v_C,ref(t)| = |e_1(t)| <= sqrt((P^-1)_11 W(t)),

so the error enters and stays in |e_1| <= sqrt((P^-1)_11 gamma) (the ultimate bound), and
from W(0) it is within (1 + eta) gamma in W after ln((W(0) - gamma) / (eta gamma)) / mu.

**Proof.**  Between samples W' = -e^T Q e + 2 sigma (u - w).  Where u = -sgn(sigma(t))
(sgn(0) = +1), 2 sigma (u - w) <= -2 |sigma| (1 - u_bar) <= 0.  Otherwise either the sign of
sigma changed since s, so |sigma(t)| <= |sigma(t) - sigma(s)| =: |delta|, or u was held with
|sigma(s)| < b, so |sigma(t)| < b + |delta|; then 2 sigma (u - w) <= 2 (1 + u_bar)(|delta| + b).
With sigma' = K A e + K B (u - w) and, going back from t, e(t - th) = e^{-A th} e(t) -
int_0^th e^{-A(th - r)} B (u - w) dr, ||e^{-A th} - I|| <= e^{a th} - 1 and |u - w| <= 1 + u_bar:

    |delta| <= int_0^T |sigma'(t - th)| dth <= T |K A e(t)| + eps |e(t)| + c_0.

So W' <= -e^T Q e + 2 (1 + u_bar)(T |K A e| + eps |e| + c_0 + b) in every case, and Young's
inequality 2 x y <= lambda x^2 + y^2 / lambda on both linear
terms gives W' <= -e^T M e + c <= -mu W + c.  The comparison lemma gives the bound on W(t);
the last line is Cauchy-Schwarz: e_1^2 = (e_1^T e)^2 <= (e_1^T P^-1 e_1)(e^T P e).  Nothing
uses more of w than |w| <= u_bar: the bound holds for every such disturbance, and so it
cannot be below :mod:`hybrid_inverter.analysis.robust_floor`'s witness (148.7 V for Table I
at 1 MHz, where this bound is 969 V).  It is DESIGN.md 5.7's Lyapunov argument with the
switching term kept and the P's level chosen by mu (Khalil, Nonlinear Systems, 3rd ed.,
Thm 4.18 and Lemma 3.4); lambda_1, lambda_2 are searched on a grid (any value is a valid
certificate: the search only sharpens it).

Small enough lambdas always give mu > 0 (a Hurwitz plant under a bounded input stays
bounded, however old the decision): the bound exists wherever u_bar < 1 and Q > 0, and its
size is what it says.  Where u_bar >= 1 there is none: the bound is inf.  Rounding: mu is
the least eigenvalue of L^T M L (P^-1 = L L^T) computed in float64 (in closed form for two
states), less 1e-9 of the largest's size (:data:`MARGIN`).

Parallel bridges on one node under the centralised law (DESIGN.md 5.5): B has a column
B_j per bridge, sigma = K e a row K_j = B_j^T P per bridge, each deciding from its own
sigma_j with its own u_bar_j = V_m ||Gamma_j||.  The proof runs per bridge and sums: with
eps_j = ||K_j A|| phi / a, c_0j = T sum_i |K_j B_i| (1 + u_bar_i) + ||K_j A|| sum_i ||B_i||
(1 + u_bar_i) phi / a^2 and weights w_j = 1 + u_bar_j, M = Q - sum_j w_j (T lambda_1
(K_j A)^T K_j A + eps_j lambda_2 I) and c = sum_j w_j (T / lambda_1 + eps_j / lambda_2 +
2 (c_0j + b_j)); one bridge is N = 1.

Everything is NumPy, batched over a leading axis of systems.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["Bound", "sampled_bound", "bound_at", "entry_time", "weighted", "MARGIN"]

#: The share of the largest eigenvalue taken off mu for rounding.
MARGIN = 1e-9

# the search for lambda_1, lambda_2 (each relative to the scale at which it alone would use
# up all of Q's decay): a coarse grid, then a finer one around its best point
_COARSE = (np.logspace(-5.0, -0.01, 22), np.logspace(-6.0, -0.01, 9))
_FINE = np.logspace(-0.25, 0.25, 7)


@dataclass(frozen=True)
class Bound:
    """The certificate of a batch of systems (arrays over the systems; per input ``(s, N)``
    for u_bar, band, eps and c0)."""

    gamma: np.ndarray  # W's ultimate level c / mu (inf: no certificate)
    mu: np.ndarray  # the rate of W' <= -mu W + c (1/s; NaN: none)
    c: np.ndarray
    pinv11: np.ndarray  # (P^-1)_11: |e_1|^2 <= pinv11 W
    lam: np.ndarray  # (systems, 2): the lambda_1, lambda_2 used
    eps: np.ndarray
    c0: np.ndarray
    band: np.ndarray
    u_bar: np.ndarray
    T: np.ndarray

    @property
    def error(self) -> np.ndarray:
        """The ultimate bound on |v_C - v_C,ref| (volts; inf: no certificate)."""
        return np.sqrt(self.pinv11 * self.gamma)

    def at(self, W0, t) -> np.ndarray:
        """The bound at time ``t`` from W(0) = ``W0`` (:func:`bound_at`)."""
        return bound_at(self.gamma, self.mu, self.pinv11, W0, t)

    def entry(self, W0, eta: float = 0.01) -> np.ndarray:
        """The entry time from W(0) = ``W0`` (:func:`entry_time`)."""
        return entry_time(self.gamma, self.mu, W0, eta)


def _per_input(v, s: int, N: int) -> np.ndarray:
    """A value per system and input (s, N) from a scalar, one per system (s,) or (s, N)."""
    v = np.asarray(v, np.float64)
    if v.ndim == 1 and v.shape[0] == s:
        v = v[:, None]
    return np.broadcast_to(v, (s, N)).copy()


def _terms(A, B, K, u_bar, T):
    """Per input j: K_j A, eps_j = ||K_j A|| phi / a and c0_j (the bound on |delta_j|
    beyond T |K_j A e| + eps_j |e|): T sum_i |K_j B_i| (1 + u_bar_i) + ||K_j A|| sum_i ||B_i||
    (1 + u_bar_i) phi / a^2."""
    a = np.linalg.norm(A, 2, axis=(-2, -1))
    KA = np.einsum("sjn,snm->sjm", K, A)
    nKA = np.linalg.norm(KA, axis=-1)
    x = a * T
    phi = np.expm1(x) - x
    eps = nKA * (phi / a)[:, None]
    wide = 1.0 + u_bar
    KB = np.abs(np.einsum("sjn,sni->sji", K, B))
    nB = np.linalg.norm(B, axis=1)  # (s, N): each input's column
    c0 = (T[:, None] * np.einsum("sji,si->sj", KB, wide)
          + nKA * (np.einsum("si,si->s", nB, wide) * phi / a**2)[:, None])
    return KA, eps, c0


def _least(S) -> np.ndarray:
    """The least eigenvalue of symmetric ``S`` (s, n, n), less the rounding margin (of the
    largest eigenvalue's size); closed form for n = 2, LAPACK otherwise."""
    if S.shape[-1] == 2:
        a, b, d = S[:, 0, 0], 0.5 * (S[:, 0, 1] + S[:, 1, 0]), S[:, 1, 1]
        mid, half = 0.5 * (a + d), np.hypot(0.5 * (a - d), b)
        return (mid - half) - MARGIN * np.maximum(np.abs(mid - half), np.abs(mid + half))
    w = np.linalg.eigvalsh(S)
    return w[:, 0] - MARGIN * np.abs(w).max(axis=-1)


def weighted(KA, eps, u_bar) -> tuple[np.ndarray, np.ndarray]:
    """The bridges' terms summed with their weights 1 + u_bar_j: N = sum_j (1 + u_bar_j)
    (K_j A)^T K_j A (s, n, n) and E = sum_j (1 + u_bar_j) eps_j (s,), from K_j A (s, N, n),
    eps (s, N) and u_bar (s, N): what M takes off Q (M = Q - T lambda_1 N - E lambda_2 I)."""
    wide = 1.0 + u_bar
    return (np.einsum("sj,sjn,sjm->snm", wide, KA, KA), np.einsum("sj,sj->s", wide, eps))


def _rate(Qt, Nt, It, T, E, l1, l2):
    """mu, the least eigenvalue of L^T M L (M = Q - T lambda_1 N - E lambda_2 I; ``Qt``,
    ``Nt``, ``It``: L^T Q L, L^T N L, L^T L), less the rounding margin, for lambdas (s,)."""
    return _least(Qt - (T * l1)[:, None, None] * Nt - (E * l2)[:, None, None] * It)


def sampled_bound(A, B, P, u_bar, T, band=0.0, K=None) -> Bound:
    """The certificate of systems with plant ``A`` (s, n, n), input ``B`` (s, n), or
    (s, n, N) for N inputs (parallel bridges under the centralised law), the law's
    Lyapunov matrix ``P`` (s, n, n) (K = B^T P, or the law's ``K`` (s, n) or (s, N, n):
    then any P > 0 with P B = K^T, the residual charged to the bound), the disturbance's
    bound ``u_bar`` = V_m ||Gamma_j|| per input, the decision's greatest age ``T``
    (seconds) and the hysteresis band in sigma_j (see the module's docstring; with N
    inputs each term below is summed over them with weight 1 + u_bar_j)."""
    A, B, P = (np.asarray(v, np.float64) for v in (A, B, P))
    if B.ndim == 2:
        B = B[..., None]
    s, n, Nin = B.shape
    T = np.broadcast_to(np.asarray(T, np.float64), (s,)).copy()
    u_bar, band = (_per_input(v, s, Nin) for v in (u_bar, band))
    K = (np.einsum("sni,snm->sim", B, P) if K is None
         else np.asarray(K, np.float64).reshape(s, Nin, n))
    # W's cross term is 2 e^T P B (u - w) = 2 sigma . (u - w) + 2 e^T R (u - w), R = P B - K^T
    # (0 for the law's own P, to rounding): each |R_j| joins eps_j, the |e| term's
    r = np.linalg.norm(np.einsum("snm,smi->sin", P, B) - K, axis=-1)
    Q = -(np.swapaxes(A, -1, -2) @ P + P @ A)
    Q = 0.5 * (Q + np.swapaxes(Q, -1, -2))
    Pinv = np.linalg.inv(P)
    L = np.linalg.cholesky(Pinv)  # P^-1 = L L^T: L^T M L has M's eigenvalues relative to P
    KA, eps, c0 = _terms(A, B, K, u_bar, T)
    eps = eps + r
    wide = 1.0 + u_bar
    N, E = weighted(KA, eps, u_bar)
    C0 = np.einsum("sj,sj->s", wide, c0 + band)
    W1 = wide.sum(axis=1)
    Lt = np.swapaxes(L, -1, -2)
    Qt, Nt, It = Lt @ Q @ L, Lt @ N @ L, Lt @ L  # relative to P: W = |L^-1 e|^2
    mu0 = np.linalg.eigvalsh(Qt)[:, 0]  # Q's own decay relative to P
    nN = np.linalg.eigvalsh(Nt)[:, -1]
    nI = np.linalg.eigvalsh(It)[:, -1]
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        s1 = mu0 / (T * nN)  # lambda_1 that alone would use up Q's decay
        s2 = np.where(E > 0, mu0 / (E * nI), 1.0)

        def best(l1, l2, start=None):
            # the grid point of least gamma per system, streamed (no (s, k) arrays)
            g_best, mu_best, c_best, b1, b2 = start or (np.full(s, np.inf),) + tuple(
                np.full(s, np.nan) for _ in range(4))
            for k in range(l1.shape[1]):
                mu = _rate(Qt, Nt, It, T, E, l1[:, k], l2[:, k])
                c = T * W1 / l1[:, k] + np.where(E > 0, E / l2[:, k], 0.0) + 2.0 * C0
                gamma = np.where(mu > 0, c / mu, np.inf)
                take = gamma < g_best
                g_best, mu_best, c_best, b1, b2 = (
                    np.where(take, x, y) for x, y in ((gamma, g_best), (mu, mu_best),
                                                      (c, c_best), (l1[:, k], b1),
                                                      (l2[:, k], b2)))
            return g_best, mu_best, c_best, b1, b2

        g1, g2 = np.meshgrid(*_COARSE, indexing="ij")
        coarse = best(s1[:, None] * g1.reshape(-1)[None], s2[:, None] * g2.reshape(-1)[None])
        f1, f2 = np.meshgrid(_FINE, _FINE, indexing="ij")
        gamma, mu, c, b1, b2 = best(coarse[3][:, None] * f1.reshape(-1)[None],
                                    coarse[4][:, None] * f2.reshape(-1)[None], coarse)
    none = ~np.all(u_bar < 1.0, axis=1) | ~np.isfinite(gamma) | ~(mu0 > 0)
    gamma = np.where(none, np.inf, gamma)
    mu = np.where(none, np.nan, mu)
    return Bound(gamma=gamma, mu=mu, c=c, pinv11=Pinv[:, 0, 0], lam=np.stack([b1, b2], -1),
                 eps=eps, c0=c0, band=band, u_bar=u_bar, T=T)


def bound_at(gamma, mu, pinv11, W0, t) -> np.ndarray:
    """The certified bound on |e_1| at time ``t`` and every later time from W(0) = ``W0``
    (of a certificate's ``gamma``, ``mu``, ``pinv11``): sqrt((P^-1)_11 (gamma + max(W0 -
    gamma, 0) e^{-mu t})); inf without a certificate, NaN where none applies."""
    gamma, mu, W0, t = (np.asarray(v, np.float64) for v in (gamma, mu, W0, t))
    with np.errstate(invalid="ignore", over="ignore"):
        excess = np.where(np.isfinite(gamma), np.maximum(W0 - gamma, 0.0) * np.exp(-mu * t),
                          0.0)
        return np.sqrt(np.asarray(pinv11, np.float64) * (gamma + excess))


def entry_time(gamma, mu, W0, eta: float = 0.01) -> np.ndarray:
    """The time after which W <= (1 + eta) gamma (|e_1| within sqrt(1 + eta) of the
    ultimate bound) from W(0) = ``W0``: 0 if it starts there, inf without a certificate."""
    gamma, mu, W0 = (np.asarray(v, np.float64) for v in (gamma, mu, W0))
    with np.errstate(invalid="ignore", divide="ignore"):
        t = np.log((W0 - gamma) / (eta * gamma)) / mu
    return np.where(~np.isfinite(gamma), np.inf, np.where(W0 <= (1.0 + eta) * gamma, 0.0, t))

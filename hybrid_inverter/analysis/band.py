"""A certified bound of the sampled law's error from its quasi-sliding band: a theorem.

Setting (:mod:`hybrid_inverter.analysis.sigma_delta`): the plain sampled law on a load
Theorem 1 covers (R, RL, RLC), the controller's model the plant.  Sampled at t_k = k dt,
e = x - Pi z obeys exactly e_{k+1} = A_d e_k + B_d u_k - D z_k, u_k = -sgn(sigma_k),
sigma_k = K e_k, with g = K B_d, h = K (A_d - I), the modulator's input v_k = (K D z_k -
h e_k) / g and sigma_{k+1} = sigma_k - g sgn(sigma_k) - g v_k.  Let rho_k = sigma_k + g
v_{k-1} (k >= 1), eps = e - Pi_s z (Pi_s the reduced recursion's periodic response to the
reference), X_k = (eps_k, eps_{k-1}) and C the companion matrix of eps_{k+1} = A_d eps_k -
(B_d / g) h eps_{k-1} + (B_d / g)(rho_{k+1} - rho_k) (exact for every k >= 1), b = (B_d / g,
0).  G_m = r_m[0] and H_m = h r_m, where r_m is that recursion's response to rho =
delta_0 (``sigma_delta.impulse_sums``; H is the response of h eps / g to rho / g); write
S = sum_p |G_2p|, S' = sum_p |G_2p+1 - G_2p|, G* = sup_m |G_m|, and S_h, S'_h, H* the
same of H; a = V_m ||K D - h Pi_s|| / g (the amplitude of v's periodic part) and
P_1 = V_m ||Pi_s[0]|| (that of (Pi_s z)_1).

**Lemma 1 (the exact split).**  For any k0 >= 1 and k > k0,
eps_k = Y_k[:n] + sum_{i=k0+1}^{k} r_{k-i} rho_i, with Y_k = C^{k-k0-1} (C X_k0 - b rho_k0),
and Y has no part on C's eigenvalue 1.  Proof: summation by parts of the recursion's
solution; the eigenvalue-1 mode l X = K eps_k - h eps_{k-1} obeys l X_{k+1} = l X_k +
(rho_{k+1} - rho_k), and l X_k - rho_k = -(K Pi_s S_d - h Pi_s + K D) z_{k-1} = 0.

**Lemma 2 (pairs).**  If sigma_a is in [-2g, 2g), rho_{a+1} = M(rho_a + g (1 - v_{a-1}))
(M reduces into [-g, g) modulo 2g: ``sigma_delta``'s identity), and if also |v_{a-1}| < 1
and rho_a is in [-g, g), then |rho_a + rho_{a+1}| <= g (1 + |v_{a-1}|).  Proof: with s =
g (1 - v) in (0, 2g), the sum is 2 rho_a + s in [-g (1 + v), g (1 + v)) without a wrap and
2 rho_a + s - 2g in [-g (1 - v), g (1 - v)) with one.

**Theorem.**  Let k0 >= 1 be a sample with sigma_k0 in [-2g, 2g) (the band), tau the
largest of |h eps_k0| / g and |h Y_k| / g over k > k0, and, where S_h < 1,

    V(tau) = (a + tau + S_h + S'_h + H*) / (1 - S_h).

If V(tau) < 1, then for every k > k0: |v_k| <= V(tau), sigma_k stays in the band, rho_k in
[-g, g), and

    |v_C,k - v_C,ref,k| = |e_1,k| <= P_1 + |Y_k[0]| + g ((1 + V(tau)) S + S' + G*),

and limsup |e_1,k| <= B = P_1 + g ((1 + V(0)) S + S' + G*): the ultimate bound.

Proof.  Induction on k from k0: |v_k0| <= a + |h eps_k0| / g <= V(tau).  Given |v_j| <=
V(tau) for k0 <= j <= k, sigma_j in the band for k0 <= j <= k and rho_j in [-g, g) for
k0 < j <= k: sigma_{k+1} = M(sigma_k + g) - g v_k, so rho_{k+1} = M(sigma_k + g) is in
[-g, g) and sigma_{k+1} in [-g (1 + V), g (1 + V)), inside the band.  In Lemma 1's sum, pair
the lags (2p, 2p + 1), i.e. rho_{a+1}, rho_a with a = k + 1 - 2p - 1 > k0: F_2p rho_{a+1} +
F_2p+1 rho_a = F_2p (rho_a + rho_{a+1}) + (F_2p+1 - F_2p) rho_a, bounded by Lemma 2 and
|rho_a| < g; an odd last lag adds at most g F*.  With F = H this gives |v_{k+1}| <= a +
tau + (1 + V) S_h + S'_h + H* = V (V's definition), which closes the induction; with F = G
the bound on e_1.  For the limsup, keep k0 and split the sum at a later sample k1: as
k -> infinity for fixed k1, Y_k and the terms with i <= k1 vanish (C's other eigenvalues lie
inside the unit circle, the filters are summable), and the pair bound applied to the terms
with i > k1 uses sup_{j >= k1} |v_j|.  So L = limsup |v| (<= V(tau) < 1) satisfies L <= a +
(1 + L) S_h + S'_h + H*, i.e. L <= V(0), and the same split with G bounds limsup |e_1,k|
by B.  The bounds are at the samples t_k (between samples v_C moves by
about i_L dt / C: 1e-3 V at 1 MHz, not bounded here), and for a trajectory that reaches a
sample k0 with V(tau) < 1 (not proved for every start: ``band_check`` finds k0 and tau for a
given one).  The theorem needs g = K B_d > 0 and every eigenvalue of C but 1 inside the unit
circle: otherwise there is no certificate.

**Computed.**  The sums run over m < N (``impulse_sums``, N even, at least 60 time
constants of C's second-slowest mode) and the tail from C's eigenvalues: the state
(r_N, r_{N-1}) on C's eigenvectors (its eigenvalue-1 part is zero: Lemma 1, so it is
dropped), |F_{N+j}| <= sum_i |d_i| |lambda_i|^j.  Every sum carries a relative MARGIN for
float64 rounding (a margin, not interval arithmetic: an independent sum over 40 slow time
constants differs by about 1e-9 relative).  Where S_h >= 1 or V(0) >= 1 there is no
certificate: the status says so.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .sigma_delta import impulse_sums, jit, orbit, reduction

__all__ = ["Band", "BandCheck", "band_bound", "band_check", "MARGIN"]

#: relative margin on every computed sum and the bound (float64 rounding of up to 2e7 terms)
MARGIN = 1e-8


@dataclass(frozen=True)
class Band:
    """The band certificate of one system (volts, or dimensionless for v)."""

    status: str  # "certified" (B < V_m), "vacuous" (B >= V_m) or "not certified"
    reason: str | None
    error: float  # B, the ultimate bound on |v_C - v_C,ref| (inf: none)
    periodic: float  # P_1 = V_m ||Pi_s[0]||
    rotation: float  # g ((1 + V(0)) S + S' + G*)
    g: float  # K B_d
    a: float  # amplitude of v's periodic part
    v_bar: float  # V(0): the bound on |v| once the transient is gone
    sums: dict  # S, S', G*, S_h, S'_h, H* (G in volts per unit rho / g: times g)
    horizon: int  # N: the terms summed before the eigenvalue tail
    f_s: float
    V_m: float

    def v_at(self, tau: float) -> float:
        """V(tau): the bound on |v| from a start whose transient is tau (inf: none)."""
        s = self.sums
        if not s or not s["S_h"] < 1.0:  # (no sums: no certificate)
            return np.inf
        return (self.a + tau + s["S_h"] + s["S'_h"] + s["H*"]) / (1.0 - s["S_h"]) * (1 + MARGIN)

    def error_at(self, tau: float) -> float:
        """The bound's part that does not decay, from a start whose transient is tau."""
        v = self.v_at(tau)
        if not v < 1.0:
            return np.inf
        s = self.sums
        return (self.periodic + self.g * ((1.0 + v) * s["S"] + s["S'"] + s["G*"])) * (1 + MARGIN)

    def to_dict(self) -> dict:
        return {k: getattr(self, k) for k in self.__dataclass_fields__}


@dataclass(frozen=True)
class BandCheck:
    """The theorem applied to one run from its initial state, against the run."""

    k0: int  # the first sample k >= 1 in the band (-1: never)
    tau: float  # max(|h eps_k0|, |h Y_k|) / g: over the run and its tail
    v_bar: float  # V(tau)
    bound: float  # P_1 + g ((1 + V(tau)) S + S' + G*): |e_1| - |Y_k[0]| never exceeds it
    excess: float  # the run's max |e_1,k| - |Y_k[0]| over k > k0
    v_max: float  # the run's max |v_k| over k >= k0 (<= V(tau))
    exits: int  # samples after k0 outside the band (0)
    certified: bool  # a certificate from this start: V(tau) < 1
    holds: bool  # a certificate (V(tau) < 1), excess <= bound, v_max <= v_bar, no exit
    error: float  # max |e_1| over the run's last reference period
    t_end: float

    def to_dict(self) -> dict:
        return {k: getattr(self, k) for k in self.__dataclass_fields__}


def _modes(C):
    """C's eigenvalues and eigenvectors, the index of its eigenvalue 1 (Lemma 1's mode)."""
    lam, V = np.linalg.eig(C)
    one = int(np.argmin(np.abs(lam - 1.0)))
    return lam, V, one


def _on_modes(C, X):
    """The state X on C's eigenvectors, its eigenvalue-1 part (zero in exact arithmetic:
    Lemma 1) dropped: (eigenvalues, eigenvectors, coordinates)."""
    lam, V, one = _modes(C)
    c = np.linalg.solve(V, X.astype(complex))
    c[one] = 0.0
    return lam, V, c


def _tail(C, state, h, n):
    """Bounds on the tail m >= N of the pair sums and the sup, from the companion state
    (r_N, r_{N-1}) on C's eigenvectors (the eigenvalue-1 part, zero in exact arithmetic,
    dropped): per filter (G, H) [even, odd - even, sup]."""
    lam, V, c = _on_modes(C, state)
    mag = np.abs(lam)
    out = np.zeros((2, 3))
    for f, row in enumerate((V[0, :], h @ V[:n, :])):
        d = np.abs(row * c)
        keep = d > 0
        out[f, 0] = np.sum(d[keep] / (1.0 - mag[keep] ** 2))
        out[f, 1] = np.sum(d[keep] * np.abs(lam[keep] - 1.0) / (1.0 - mag[keep] ** 2))
        out[f, 2] = np.sum(d[keep])
    return out


def _horizon(C) -> int:
    lam, _, one = _modes(C)
    mag = np.sort(np.abs(np.delete(lam, one)))[::-1]
    second = mag[1] if mag.size > 1 else 0.0
    steps = 60.0 / max(1e-300, -np.log(second)) if second > 0 else 0.0
    N = int(min(2e7, max(2000.0, steps)))
    return N + N % 2


def band_bound(params) -> Band:
    """The theorem's ultimate bound B for one system of ``params`` (the plain sampled law on
    a load Theorem 1 covers, the model the plant: ParameterError otherwise)."""
    m, D, h, Pi_s, C = reduction(params, "the band certificate")
    n = m.A.shape[0]
    lam, _, one = _modes(C)
    if not m.g > 0.0:  # the band [-2g, 2g) and M need g = K B_d > 0
        return _none(m, Pi_s, D, h, f"g = K B_d = {m.g:.4g} is not positive: no band")
    if not np.max(np.abs(np.delete(lam, one))) < 1.0:
        return _none(m, Pi_s, D, h, "the reduced recursion is not stable (an eigenvalue "
                     "other than 1 is not inside the unit circle)")
    N = _horizon(C)
    head, state = jit(impulse_sums)(m.Ad, m.Bd, h, m.g, N)
    tail = _tail(C, state, h, n)
    up = 1.0 + MARGIN
    sums = {"S": (head[0, 1] + tail[0, 0]) * up, "S'": (head[0, 2] + tail[0, 1]) * up,
            "G*": max(head[0, 3], tail[0, 2]) * up,
            "S_h": (head[1, 1] + tail[1, 0]) * up, "S'_h": (head[1, 2] + tail[1, 1]) * up,
            "H*": max(head[1, 3], tail[1, 2]) * up}
    if min(sums.values()) < 0.0:  # (cannot happen with every mode inside the circle)
        return _none(m, Pi_s, D, h, "a filter sum came out negative in float64")
    base = _none(m, Pi_s, D, h, None)
    band = Band(**{**base.to_dict(), "sums": sums, "horizon": N})
    v = band.v_at(0.0)
    if not 0.0 <= v < 1.0:
        why = (f"the modulator's input may reach |v| = {v:.4g} >= 1 (the pair sums of h's "
               f"filter S_h = {sums['S_h']:.4g}): the band is not proved to hold")
        return Band(**{**band.to_dict(), "status": "not certified", "reason": why,
                       "v_bar": v})
    B = band.error_at(0.0)
    return Band(**{**band.to_dict(), "status": "certified" if B < m.V_m else "vacuous",
                   "reason": None if B < m.V_m else
                   f"the bound {B:.4g} V is not below V_m = {m.V_m:.4g} V",
                   "error": B, "rotation": B / up - band.periodic, "v_bar": v})


def _none(m, Pi_s, D, h, reason) -> Band:
    return Band("not certified", reason, np.inf, float(m.V_m * np.linalg.norm(Pi_s[0])),
                np.inf, float(m.g), float(m.V_m * np.linalg.norm(m.K @ D - h @ Pi_s) / m.g),
                np.inf, {}, 0, float(m.f_s), float(m.V_m))


def band_check(params, t_end: float | None = None, band: Band | None = None) -> BandCheck:
    """Run one system of ``params`` from its initial state over ``t_end`` (default: its
    own) and apply the theorem from the run's first sample in the band: its transient
    tau, V(tau) and bound, against the run's own |e_1| - |Y_k[0]| at every later sample
    (no tolerance beyond :data:`MARGIN`).  ``holds`` False is a bug in the theorem or in
    the loop."""
    band = band_bound(params) if band is None else band
    (m, D, h, Pi_s, C), out, t_end = orbit(params, t_end, "the band check")
    n = m.A.shape[0]
    err, k0, tau, excess, Y, v_max, exits = (out[6], out[8], out[9], out[10], out[11],
                                             out[12], out[13])
    if k0 >= 0:  # the transient after the run: |h Y_j| <= sum_i |h V_i| |c_i|
        _, V, c = _on_modes(C, Y)
        tau = max(tau, float(np.sum(np.abs(h @ V[:n, :]) * np.abs(c))) / m.g)
    v_bar = band.v_at(tau) if k0 >= 0 else np.inf
    bound = band.error_at(tau) if k0 >= 0 else np.inf
    certified = bool(k0 >= 0 and np.isfinite(bound))
    holds = bool(certified and excess <= bound and v_max <= v_bar and exits == 0)
    return BandCheck(int(k0), float(tau), float(v_bar), float(bound), float(excess),
                     float(v_max), int(exits), certified, holds, float(err[0]), t_end)

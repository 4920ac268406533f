"""The sampled law's switching function is a first-order sigma-delta modulator: an exact
reduction of a sharp certificate to one bound on a rotation sequence (DESIGN.md 5.7).

For the plain sampled law on a load Theorem 1 covers (the controller's model the plant),
the error e = x - Pi z sampled at t_k = k dt obeys exactly

    e_{k+1} = A_d e_k + B_d u_k - D z_k,   u_k = -sgn(sigma_k),  sigma_k = K e_k  (sgn 0 = +1),

with D = int_0^dt e^{A (dt - s)} B Gamma e^{S s} ds (the reference's input over one sample:
the top-right block of expm([[A, B Gamma], [0, S]] dt)).  With g = K B_d, h = K (A_d - I)
and the modulator's input v_k = (K D z_k - h e_k) / g, sigma is a first-order sigma-delta
modulator's accumulator:

    sigma_{k+1} = sigma_k - g sgn(sigma_k) - g v_k.

**Identity.** For x in [-2g, 2g), x - g sgn(x) = M(x + g), M(y) = y - 2g floor((y + g) / 2g)
(y reduced into [-g, g)).  So once sigma_k is in [-2g, 2g), rho = sigma + g v_{k-1} lies in
[-g, g) from the next sample on and turns as a rotation of the circle [-g, g):

    rho_{k+1} = M(rho_k + g (1 - v_{k-1})),     sigma_k = -g v_{k-1} + rho_k,

for as long as |v| < 1 (then sigma_k = rho_k - g v_{k-1} stays in (-2g, 2g)).  Proof: the
first line, case by case (x >= 0: x - g = M(x + g); x < 0: x + g = M(x + g)).

**Reduction.** Putting sigma_k = rho_k - K D z_{k-1} + h e_{k-1} into g u_k = sigma_{k+1} -
sigma_k - h e_k + K D z_k gives g u_k = (rho_{k+1} - rho_k) + K D z_{k-1} - h e_{k-1}, so

    e_{k+1} = A_d e_k - (B_d / g) h e_{k-1} - D z_k + (B_d / g) K D z_{k-1}
              + (B_d / g)(rho_{k+1} - rho_k):

a linear recursion driven by the reference and by rho.  Its zero-mean periodic response
to the reference with rho = 0, e = Pi_s z (``Pi_s`` solves Pi_s S_d = A_d Pi_s + (B_d / g)
(K D - h Pi_s) S_d^-1 - D, S_d = e^{S dt}), is the part the term -g v_{k-1} of sigma causes:
the sampled-data estimate of DESIGN.md 5.4 made exact (0.35 V of the 0.38 V at Table I,
1 MHz).  The rest is e - Pi_s z = G * rho + T: a fixed linear filter G of rho alone and a
transient T that decays with the slow mode (K Pi_s S_d - h Pi_s + K D = 0, so T has no part
on the recursion's eigenvalue 1).  A bound on the error is therefore the periodic part's
amplitude plus a bound on |(G * rho)_1| (and T) for a rotation sequence rho whose angle is
g (1 - v_k), v_k nearly the sinusoid itself.  The bound that uses only |rho| < g, ``worst``
= g sum_k |G_1[k]|, is what any argument ignoring the rotation can give: it is vacuous.
G_1 is nearly of one sign (the slow mode), so (G * rho)_1 is about G(1) times rho's
exponentially weighted mean over the slow mode's time, and ``worst`` is G(1) g: a sharp
certificate needs that weighted mean of a sawtooth of a slowly swept rotation (its
discrepancy) to be small, not only rho to be bounded.  :func:`sigma_delta` runs the loop,
checks the identity at every sample, and measures the two parts beside that worst case.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cache

import numpy as np

from ..model.params import ParameterError
from .robust_floor import sampled_system

__all__ = ["SigmaDelta", "sigma_delta", "reference_response", "companion", "exact_input",
           "impulse_sums", "jit",
           "reduction", "orbit"]


@dataclass(frozen=True)
class SigmaDelta:
    """The identity checked along one run and the error's two parts (volts)."""

    g: float  # K B_d: sigma's step per unit of u - v
    entry: int  # the first sample with sigma in [-2g, 2g) (-1: never)
    exits: int  # samples after entry with sigma outside [-2g, 2g) (0 while |v| < 1)
    v_max: float  # max |v_k| after entry (the identity needs < 1)
    residual: float  # max |rho_{k+1} - M(sigma_k + g)| / g after entry (rounding)
    rho_range: tuple[float, float]  # min and max of rho / g after entry (in [-1, 1))
    error: float  # max |e_1| over the last reference period (simulate's tracking_error)
    periodic: float  # amplitude of (Pi_s z)_1: the mean part, exact
    sawtooth: float  # max |e_1 - (Pi_s z)_1| over the last period: G * rho (+ transient)
    worst: float  # g sum |G_1|: the bound from |rho| < g alone
    f_s: float
    t_end: float

    def to_dict(self) -> dict:
        return {k: getattr(self, k) for k in self.__dataclass_fields__}


def _orbit(Ad, Bd, D, K, h, g, e0, omega, dt, V_m, n_steps, period, Pi, C):  # pragma: no cover
    # The exact sampled loop of one system from e0, with the identity checked at every
    # sample.  Also (for :mod:`hybrid_inverter.analysis.band`): from k0, the first sample
    # k >= 1 with sigma_k in [-2g, 2g), the transient Y_k = C^(k - k0 - 1) (C X_k0 - b rho_k0)
    # of the reduced recursion (X_k = (eps_k, eps_k-1), eps = e - Pi z, b = (B_d / g, 0)):
    # tau = max |h Y_k| / g over k > k0 (and |h eps_k0| / g), excess = max |e_1| - |Y_k,1|
    # over k > k0, Y after the last sample, and max |v_k| and the band's exits over k >= k0
    n = Ad.shape[0]
    e = e0.copy()
    y = np.zeros(n)
    dz = np.zeros(n)
    eps = np.zeros(n)
    eps_prev = np.zeros(n)
    Y = np.zeros(2 * n)
    Yn = np.zeros(2 * n)
    entry, exits, k0 = -1, 0, -1
    v_max, resid, r_lo, r_hi = 0.0, 0.0, np.inf, -np.inf
    tau, excess, v0max, exits0 = 0.0, -np.inf, 0.0, 0
    err = np.zeros(n_steps // period + 1)
    saw = np.zeros(n_steps // period + 1)
    pending = False  # M(sigma_k + g) of the last sample, to compare with rho_{k+1}
    want = v_prev = 0.0
    for k in range(n_steps):
        z0, z1 = V_m * np.sin(omega * k * dt), V_m * np.cos(omega * k * dt)
        s = 0.0
        he = 0.0
        for r in range(n):
            s += K[r] * e[r]
            he += h[r] * e[r]
            eps[r] = e[r] - (Pi[r, 0] * z0 + Pi[r, 1] * z1)
        kdz = 0.0
        for r in range(n):
            dz[r] = D[r, 0] * z0 + D[r, 1] * z1  # the reference's input over the sample
            kdz += K[r] * dz[r]
        v = (kdz - he) / g
        if pending:  # rho_k = sigma_k + g v_{k-1} against M(sigma_{k-1} + g)
            rho = s + g * v_prev
            resid = max(resid, abs(rho - want))
            r_lo, r_hi = min(r_lo, rho), max(r_hi, rho)
        inside = -2.0 * g <= s < 2.0 * g
        if entry < 0 and inside:
            entry = k
        if entry >= 0:
            if not inside:
                exits += 1
            v_max = max(v_max, abs(v))
        if k0 >= 0:  # the transient at k > k0, then one step of C
            v0max = max(v0max, abs(v))
            if not inside:
                exits0 += 1
            hy = 0.0
            for r in range(n):
                hy += h[r] * Y[r]
            tau = max(tau, abs(hy) / g)
            excess = max(excess, abs(e[0]) - abs(Y[0]))
            for r in range(2 * n):
                acc = 0.0
                for c in range(2 * n):
                    acc += C[r, c] * Y[c]
                Yn[r] = acc
            for r in range(2 * n):
                Y[r] = Yn[r]
        elif k >= 1 and inside:  # k0: Y_{k0+1} = C X_k0 - b rho_k0
            k0 = k
            v0max = abs(v)
            rho0 = s + g * v_prev
            he0 = 0.0
            for r in range(n):
                he0 += h[r] * eps[r]
            tau = abs(he0) / g
            for r in range(2 * n):
                acc = 0.0
                for c in range(n):
                    acc += C[r, c] * eps[c] + C[r, n + c] * eps_prev[c]
                Y[r] = acc - (Bd[r] / g * rho0 if r < n else 0.0)
        pending = entry >= 0 and inside
        want = s + g - 2.0 * g * np.floor((s + 2.0 * g) / (2.0 * g))  # M(s + g)
        v_prev = v
        j = (n_steps - 1 - k) // period  # periods counted back from the end: 0 the last
        err[j] = max(err[j], abs(e[0]))
        saw[j] = max(saw[j], abs(eps[0]))
        u = -1.0 if s >= 0.0 else 1.0
        for r in range(n):
            acc = Bd[r] * u - dz[r]
            for c in range(n):
                acc += Ad[r, c] * e[c]
            y[r] = acc
        for r in range(n):
            eps_prev[r] = eps[r]
            e[r] = y[r]
    return (entry, exits, v_max, resid, r_lo, r_hi, err, saw, k0, tau, excess, Y, v0max,
            exits0)


def impulse_sums(Ad, Bd, h, g, N):  # pragma: no cover - compiled
    # The reduced recursion's response to rho = delta_0, r_{k+1} = A_d r_k - (B_d / g) h
    # r_{k-1} + (B_d / g)(rho_{k+1} - rho_k): G_m = r_m[0] (v_C's) and H_m = h r_m, m < N.
    # Per filter: sum |.|, the pair sums sum_p |F_2p| and sum_p |F_2p+1 - F_2p|, sup |.|;
    # and (r_N, r_{N-1}), the companion state the tail starts from
    n = Ad.shape[0]
    r = Bd / g
    prev = np.zeros(n)
    nxt = np.zeros(n)
    out = np.zeros((2, 4))  # rows G, H; columns l1, even, odd - even, sup
    last = np.zeros(2)
    for m in range(N):
        hr = 0.0
        hp = 0.0
        for c in range(n):
            hr += h[c] * r[c]
            hp += h[c] * prev[c]
        for f in range(2):
            x = r[0] if f == 0 else hr
            out[f, 0] += abs(x)
            out[f, 3] = max(out[f, 3], abs(x))
            if m % 2 == 0:
                out[f, 1] += abs(x)
            else:
                out[f, 2] += abs(x - last[f])
            last[f] = x
        for i in range(n):
            acc = -Bd[i] / g * hp - (Bd[i] / g if m == 0 else 0.0)
            for c in range(n):
                acc += Ad[i, c] * r[c]
            nxt[i] = acc
        for i in range(n):
            prev[i] = r[i]
            r[i] = nxt[i]
    state = np.zeros(2 * n)
    state[:n] = r
    state[n:] = prev
    return out, state


@cache
def jit(fn):
    """``fn`` compiled by numba once a process (heavy: imported only here)."""
    import numba as nb

    return nb.njit(fn)


def exact_input(A, B, Gamma, omega, dt):
    """D = int_0^dt e^{A (dt - s)} B Gamma e^{S s} ds and S_d = e^{S dt}."""
    import scipy.linalg  # (heavy: only here)

    n = A.shape[0]
    S = np.array([[0.0, omega], [-omega, 0.0]])
    M = np.zeros((n + 2, n + 2))
    M[:n, :n], M[:n, n:], M[n:, n:] = A, np.outer(B, Gamma), S
    E = scipy.linalg.expm(M * dt)
    return E[:n, n:], E[n:, n:]


def companion(Ad, Bd, h, g):
    """C: the reduced recursion eps_{k+1} = A_d eps_k - (B_d / g) h eps_{k-1} (+ its input)
    on X_k = (eps_k, eps_{k-1})."""
    n = Ad.shape[0]
    return np.block([[Ad, -np.outer(Bd, h) / g], [np.eye(n), np.zeros((n, n))]])


def reference_response(Ad, Bd, D, Sd, K, h, g):
    """Pi_s: the zero-mean periodic response e_k = Pi_s z_k of the reduced recursion to the
    reference (rho = 0), solving Pi_s S_d = A_d Pi_s + (B_d / g)(K D - h Pi_s) S_d^-1 - D."""
    n = Ad.shape[0]
    Si = np.linalg.inv(Sd)
    Bg = np.outer(Bd, h) / g
    # column-major vec: vec(A X B) = (B^T kron A) vec(X)
    lhs = np.kron(Sd.T, np.eye(n)) - np.kron(np.eye(2), Ad) + np.kron(Si.T, Bg)
    rhs = (np.outer(Bd, K @ D) / g) @ Si - D
    return np.linalg.solve(lhs, rhs.reshape(-1, order="F")).reshape((n, 2), order="F")


def reduction(params, what: str):
    """The reduced recursion of one system of ``params`` (``what`` named in the errors):
    its :class:`~hybrid_inverter.analysis.robust_floor.Sampled` system, D, h, Pi_s and C."""
    m = sampled_system(params, what)
    n = m.A.shape[0]
    D, Sd = exact_input(m.A, m.B, m.sol.Gamma, m.omega, 1.0 / m.f_s)
    h = m.K @ (m.Ad - np.eye(n))
    Pi_s = reference_response(m.Ad, m.Bd, D, Sd, m.K, h, m.g)
    return m, D, h, Pi_s, companion(m.Ad, m.Bd, h, m.g)


def orbit(params, t_end: float | None, what: str):
    """Run the exact loop (``_orbit``) of one system of ``params`` from its initial state
    over ``t_end`` (default: the parameters' own): the reduction's parts, the loop's
    outputs and t_end."""
    parts = reduction(params, what)
    m, D, h, Pi_s, C = parts
    p = params.flat()
    t_end = float(p.run.t_end[0]) if t_end is None else float(t_end)
    if not 0.0 < t_end:
        raise ParameterError(f"t_end must be > 0 for {what}")
    n = m.A.shape[0]
    z0 = np.array([0.0, m.V_m])
    if int(np.asarray(p.run.start).reshape(-1)[0]) == 1:  # on the reference
        e0 = np.zeros(n)
    else:
        x0 = np.array([float(p.run.v_C0[0]), float(p.run.i_L0[0]),
                       float(p.run.i_o0[0])][:n])
        e0 = x0 - m.sol.Pi @ z0
    n_steps = int(round(t_end * m.f_s))
    out = jit(_orbit)(m.Ad, m.Bd, D, m.K, h, m.g, e0, m.omega, 1.0 / m.f_s, m.V_m,
                      n_steps, m.period, Pi_s, C)
    return parts, out, t_end


def sigma_delta(params, t_end: float | None = None) -> SigmaDelta:
    """Run one system of ``params`` (a load Theorem 1 covers, the model the plant, the plain
    sampled law) over ``t_end`` (default: the parameters' own) from its initial state, check
    the identity at every sample and split its error (the module's docstring)."""
    (m, D, h, Pi_s, C), out, t_end = orbit(params, t_end, "the sigma-delta reduction")
    entry, exits, v_max, resid, r_lo, r_hi, err, saw = out[:8]
    # the filter's tail: ten of its slowest time constants (cut there, the sum misses
    # e^-10 of itself: 252.796 V of 252.807 V at Table I, 1 MHz).  The reduced recursion's
    # eigenvalue 1 is the mode sigma_k - h e_{k-1} = rho_k - K D z_{k-1}: for rho = delta_0
    # it is delta_k, so its only trace in G is at k = 0 and G is summable
    lam = np.abs(np.linalg.eigvals(C))
    slow = lam[np.abs(lam - 1.0) > 1e-13].max()
    tail = int(min(2e8, 10.0 / max(1e-300, -np.log(slow))))
    worst = m.g * jit(impulse_sums)(m.Ad, m.Bd, h, m.g, tail + 1)[0][0, 0]
    return SigmaDelta(m.g, int(entry), int(exits), float(v_max), float(resid / m.g),
                      (float(r_lo / m.g), float(r_hi / m.g)), float(err[0]),
                      float(m.V_m * np.linalg.norm(Pi_s[0])), float(saw[0]),
                      float(worst), m.f_s, t_end)

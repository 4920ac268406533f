"""The band's bound sharpened: the rotation's worst case over the reference's own schedule,
computed by dynamic programming (a computer-assisted refinement of
:mod:`hybrid_inverter.analysis.band`).

Setting and notation are :mod:`~hybrid_inverter.analysis.band`'s: rho_k = g (2 theta_k - 1)
with theta on the circle [0, 1), theta_{k+1} = theta_k + (1 - v_{k-1}) / 2 (mod 1) once in
the band, e_1 = (Pi_s z)_1 + Y[0] + sum_{i>=0} G_i rho_{k-i}, and v = v_ref - h eps / g
with v_ref,k = (K D - h Pi_s) z_k / g, a known sinusoid.

**The slow mode.** On C's eigenvectors the filter's state after the first lag, X_1 = C b -
b (b = (B_d / g, 0) has 2n entries), has no eigenvalue-1 part (l X_1 = K r_1 - h r_0 = 0),
so for i >= 1 G_i = c_G lam^(i-1) + (the other modes) and H_i = h r_i = c_H lam^(i-1) +
(...), lam the slowest eigenvalue (real, in (0, 1)). Write R_G = |G_0| + sum_m |d_m| / (1
- |lam_m|) over
the other modes (and R_H the same for H): then

    |e_1,k - (Pi_s z_k)_1 - Y_k[0] - g c_G s_k| <= g R_G,
    |h eps_k / g - c_H s_k - h Y_k / g| <= R_H,     s_k = sum_{i>=1} lam^(i-1) rho_{k-i} / g,

so the slow part g c_G s_k carries the error and (c_H / (g c_G)) times it the feedback.

**Lemma (the worst rotation).**  Let delta >= 0 and suppose that, from some sample on,
|v_j - v_ref,j| <= delta.  Then limsup |s_k| <= D(delta), the value of the game in which an
adversary picks every angle alpha_j in [(1 - v_ref,j-2 - delta) / 2, (1 - v_ref,j-2 +
delta) / 2] and the start, to maximise (or minimise) sum_{i>=0} lam^i f(theta_{k-1-i}),
f(theta) = 2 theta - 1.  D is computed exactly up to the discretisation, as an upper bound:
theta in N cells, f by its supremum on a cell, the predecessors of a cell the cells that
meet it minus the angle interval (an over-approximation), and the schedule periodic with
P samples (the reference's period times q, P = q f_s / f an integer).  The forward
recursion W_j(cell) = sup f + lam max(predecessors' W_{j-1}) is monotone and satisfies
T(W + c) = T(W) + lam^P c over a period, so for any W, eps = max(T(W) - W) gives
W* <= W + eps / (1 - lam^P) for the fixed point (the infinite past), and the largest W
over the last pass plus eps / (1 - lam^P) bounds D.

**Theorem.**  Start from the band's theorem: limsup |v| <= V(0) and the pair bound give
limsup |h eps / g| <= (1 + V(0)) S_h + S'_h + H* = V(0) - a =: delta_0 (V's definition).
Given delta_n, E_n = g |c_G| D(delta_n + eta) bounds limsup |g c_G s| (eta = 1e-9: the
limsup's slack), and delta_{n+1} = |c_H / (g c_G)| E_n + R_H + eta bounds limsup |h eps / g|
again.  Every E_n is a limsup bound, so

    limsup |v_C - v_C,ref| <= B = P_1 + E_n + g R_G    for every n,

and the iteration stops when delta no longer falls.

**Lemma (the slow feedback).**  The feedback's slow part u_j = c_H s_j moves slowly:
s_{j+1} = lam s_j + f(theta_j), so |u_{j+1} - u_j| <= eps = |c_H| (1 + (1 - lam) s_bar)
where |s| <= s_bar.  Cut the schedule into blocks of B samples (B divides P).  Over a
block, u stays within B eps of its value at the block's start, which lies in one of the
cells of width w covering [-U, U], U = limsup |u| <= |c_H / (g c_G)| E_n.  So, eventually,
the true play is a play of the slow game: in each block the adversary picks one cell
(offset c) and then every angle within hw = R_H + w / 2 + B eps of (1 - v_ref + c) / 2.
Its value bounds limsup |s| again (the same DP, a maximum over the offsets at each block's
end), and E_{n+1} = g |c_G| D_slow(E_n).  ``slow_feedback`` runs it after the iteration
above, until E stops falling.  The angle intervals stay inside (0, 1)
since a + delta_n <= V(0) < 1 (the band holds).  Nothing here uses the trajectory beyond the
band's hypotheses; the DP replaces the pair lemma's worst phase by the worst of all phases
and angles the reference's schedule allows.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np

from .band import Band, _modes, _on_modes, band_bound
from .sigma_delta import jit, reduction

__all__ = ["BandDP", "band_dp", "P_MAX", "CELLS"]

#: the longest schedule (samples) the DP runs over (q reference periods)
P_MAX = 200_000
#: the phase cells by default (the cells over-approximate the game: finer ones sharpen it)
CELLS = 1024
#: the limsup's slack added to every delta
ETA = 1e-9
#: the DP's relative margin on its sums and bounds: float64's eigen-decomposition of C
#: moves 1 - lam and c_G by up to 1e-8 relative (a reviewer's long-double check, 2 MHz)
DP_MARGIN = 1e-6


@dataclass(frozen=True)
class BandDP:
    """The DP-sharpened band bound of one system (volts; delta dimensionless)."""

    status: str  # "certified", "vacuous" or "not certified"
    reason: str | None
    error: float  # B: the ultimate bound on |v_C - v_C,ref| (inf: none)
    band: float  # the band theorem's bound it starts from
    periodic: float  # P_1
    slow: float  # E_n: the slow mode's part
    remainder: float  # g R_G: the other modes and lag 0
    delta: float  # the last bound on |v - v_ref| used
    steps: list = field(default_factory=list)  # (delta_n, E_n) per iteration
    period: int = 0  # P: samples of the periodic schedule
    cells: int = 0
    seconds: float = 0.0
    feedback: list = field(default_factory=list)  # the slow game: (U, E, block, offsets)

    def to_dict(self) -> dict:
        return {k: getattr(self, k) for k in self.__dataclass_fields__}


def _pass(W, alo, ahi, lam, fmax, ext, dq):  # pragma: no cover - compiled
    # one period of W_j(m) = fmax[m] + lam max{W_{j-1}(m'): m' meets cell m - [alo, ahi]},
    # in place; returns the largest W over the period (the window's maximum by a monotone
    # deque over W_{j-1} laid out from cell lo on)
    N = W.size
    best = -np.inf
    for j in range(alo.size):
        # the predecessors: cells m + lo .. m + hi (widened by 1e-9 of a cell: a grid-aligned
        # end rounded the wrong way must not drop one)
        lo = int(np.floor(-ahi[j] * N - 1e-9))
        hi = int(np.floor(1.0 - alo[j] * N + 1e-9))
        w = hi - lo + 1
        if w >= N:
            mx = W.max()
            for m in range(N):
                W[m] = fmax[m] + lam * mx
        else:
            start = lo % N
            for t in range(N + w - 1):  # ext[t] = W_{j-1}(lo + t)
                i = start + t
                while i >= N:
                    i -= N
                ext[t] = W[i]
            head = 0
            tail = 0
            for t in range(N + w - 1):
                while tail > head and ext[dq[tail - 1]] <= ext[t]:
                    tail -= 1
                dq[tail] = t
                tail += 1
                m = t - w + 1  # the window of cell m is ext[m .. m + w - 1]
                if m >= 0:
                    while dq[head] < m:
                        head += 1
                    W[m] = fmax[m] + lam * ext[dq[head]]
        mx = W.max()
        if mx > best:
            best = mx
    return best


def _value(alo, ahi, lam, cells, sign, rounds=2, shifts=None, block=0) -> float:
    """An upper bound on the game's value (the module's Lemma) for f (sign +1) or -f.
    With ``shifts`` (angle offsets) the slow game: in every block of ``block`` steps the
    adversary takes one offset for the whole block, the angle intervals ``alo``, ``ahi``
    shifted by it."""
    m = np.arange(cells)
    fmax = 2.0 * (m + 1) / cells - 1.0 if sign > 0 else 1.0 - 2.0 * m / cells
    ext, dq = np.empty(2 * cells), np.empty(2 * cells, np.int64)
    lam_P = lam ** alo.size
    run = jit(_pass)

    def period(W):  # one period of the recursion, in place; the largest W over it
        if shifts is None:
            return run(W, alo, ahi, lam, fmax, ext, dq)
        best = -np.inf
        for start in range(0, alo.size, block):
            lo, hi = alo[start:start + block], ahi[start:start + block]
            out = np.full(cells, -np.inf)
            for shift in shifts:
                Wq = W.copy()
                best = max(best, run(Wq, lo + shift, hi + shift, lam, fmax, ext, dq))
                np.maximum(out, Wq, out=out)
            W[:] = out
        return best

    W = np.zeros(cells)
    for _ in range(rounds):  # towards the fixed point, its level extrapolated
        before = W.copy()
        period(W)
        W += float(np.mean(W - before)) * lam_P / (1.0 - lam_P)
    before = W.copy()
    best = period(W)
    eps = max(0.0, float(np.max(W - before)))
    return best + eps / (1.0 - lam_P)


def _angles(vref, half):
    """The angle intervals (1 - v) / 2 for v within ``half`` of ``vref``, widened by 1e-12
    for float64's rounding."""
    return (1.0 - vref - half) / 2.0 - 1e-12, (1.0 - vref + half) / 2.0 + 1e-12


def _period(f_s: float, omega: float) -> int | None:
    """P = q f_s / f, the least whole number of samples that is q reference periods: the
    schedule is periodic only where f_s / f = P / q exactly (to float64's rounding; a
    frequency off by 1e-9 would drift without bound, so None)."""
    per = f_s * 2.0 * math.pi / omega
    for q in range(1, 1000):
        P = round(q * per)
        if P > P_MAX:
            return None
        if abs(q * per - P) <= 1e-12 * P:  # (float64's rounding of f_s / f, no more)
            return int(P)
    return None


def band_dp(params, cells: int = CELLS, band: Band | None = None, max_steps: int = 12,
            slow_feedback: bool = False, slow_cells: int = 512,
            slow_width: float = 0.004, slow_offsets: int = 20) -> BandDP:
    """The DP-sharpened ultimate bound of one system of ``params`` (the band theorem's
    scope: ParameterError outside it).  Seconds to a minute: the DP runs over the
    reference's period in samples, times ``cells``, per iteration.  With
    ``slow_feedback``, then the slow game (the module's last lemma: ``slow_cells`` phase
    cells, ``slow_offsets`` offset cells, each at least ``slow_width`` wide): minutes."""
    t0 = time.perf_counter()
    band = band_bound(params) if band is None else band
    m, D, h, Pi_s, C = reduction(params, "the band certificate")
    n = m.A.shape[0]

    def none(reason):
        return BandDP("not certified", reason, np.inf, band.error, band.periodic, np.inf,
                      np.inf, np.inf, [], 0, cells, time.perf_counter() - t0)

    if not np.isfinite(band.error):
        return none(f"the band theorem gives no bound ({band.reason})")
    P = _period(m.f_s, m.omega)
    if P is None:
        return none(f"no whole number of reference periods is a whole number of samples "
                    f"within {P_MAX:,} (f_s / f = {m.f_s * 2 * math.pi / m.omega:.9g})")
    lam, V, one = _modes(C)
    order = [i for i in np.argsort(-np.abs(lam)) if i != one]
    s = order[0]
    if abs(lam[s].imag) > 0 or not 0.0 < lam[s].real < 1.0:
        return none("the slowest mode is not real and in (0, 1)")
    b = np.r_[m.Bd / m.g, np.zeros(n)]
    X1 = C @ b - b
    _, _, c = _on_modes(C, X1)
    others = order[1:]
    cG = float((V[0, s] * c[s]).real)
    cH = float((h @ V[:n, s] * c[s]).real)
    mags = np.abs(lam[others])
    up = 1.0 + DP_MARGIN
    R_G = (abs(b[0]) + float(np.sum(np.abs(V[0, others] * c[others]) / (1.0 - mags)))) * up
    R_H = (abs(h @ b[:n]) + float(np.sum(np.abs(h @ V[:n, others] * c[others])
                                         / (1.0 - mags)))) * up
    kappa = abs(cH / (m.g * cG)) * up
    j = np.arange(P) - 2  # the step into sample j turns by (1 - v_{j-2}) / 2
    cv = (m.K @ D - h @ Pi_s) / m.g
    vref = m.V_m * (cv[0] * np.sin(m.omega * j / m.f_s) + cv[1] * np.cos(m.omega * j / m.f_s))
    lam_s = float(lam[s].real)
    delta = band.v_bar - band.a  # the band theorem's limsup bound on |h eps / g|
    steps, E = [], np.inf
    for _ in range(max_steps):
        d = delta + ETA
        alo, ahi = _angles(vref, d)
        value = max(_value(alo, ahi, lam_s, cells, 1), _value(alo, ahi, lam_s, cells, -1))
        E_n = m.g * abs(cG) * value * up
        steps.append((float(delta), float(E_n)))
        E = min(E, E_n)
        nxt = kappa * E + R_H + ETA
        if not nxt < delta * (1.0 - 1e-3):
            break
        delta = nxt
    feedback = []
    for _ in range(max_steps if slow_feedback else 0):  # the slow game
        U = kappa * E + ETA  # limsup |c_H s|: the feedback's slow part
        s_bar = E / (m.g * abs(cG)) * up + ETA  # limsup |s|
        eps = abs(cH) * (1.0 + (1.0 - lam_s) * s_bar) * up  # |c_H (s_{j+1} - s_j)|
        wc = max(slow_width, 2.0 * U / slow_offsets)
        B = max(d for d in range(1, P + 1) if P % d == 0 and d <= max(1.0, wc / (4 * eps)))
        nc = max(1, math.ceil(2.0 * U / wc))
        shifts = (-U + wc * (np.arange(nc) + 0.5)) / 2.0  # the offsets' cells, as angles
        hw = R_H + wc / 2.0 + B * eps + ETA  # a step's freedom around its block's offset
        alo, ahi = _angles(vref, hw)
        value = max(_value(alo, ahi, lam_s, slow_cells, sign, shifts=shifts, block=B)
                    for sign in (1, -1))
        E_n = m.g * abs(cG) * value * up
        feedback.append((float(U), float(E_n), int(B), int(nc)))
        if not E_n < E * (1.0 - 5e-3):
            E = min(E, E_n)
            break
        E = E_n
    if feedback:  # the slow game's bound on |h eps / g|: its slow part and the rest
        delta = min(delta, feedback[-1][0] + R_H)
    B = (band.periodic + E + m.g * R_G) * up
    return BandDP("certified" if B < m.V_m else "vacuous",
                  None if B < m.V_m else f"the bound {B:.4g} V is not below V_m = {m.V_m:.4g} V",
                  float(B), band.error, band.periodic, float(E), float(m.g * R_G),
                  float(delta), steps, P, cells, time.perf_counter() - t0, feedback)

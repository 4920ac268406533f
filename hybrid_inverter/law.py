"""The sampled switching law and its variants (DESIGN.md 5.2), in the scalar row form.

sigma_k = B^T P e_k = g x_k - h z_k with e_k = x_k - Pi z_k of the controller's model
(g = B^T P, h = g Pi); sign(0) = +1.  Then, in this order:

* ``delay`` d >= 0 samples: the law acts on sigma_{k-d} (on sigma_0 while k < d), kept in
  a ring of D slots (D the batch's longest delay; sigma_k goes to slot k mod D after the
  law has read slot (k - d) mod D): O(1) work per sample whatever the delay (the ring is
  a block of rows, :attr:`hybrid_inverter.step.Layout.blocks`);
* ``hysteresis`` h >= 0 (amperes): u_{k-1} is kept while |sigma| < h g_iL, i.e. while the
  error, measured as the inductor current that would give the same sigma, is inside a band
  of h amperes.  g_iL = (B^T P)_{i_L} = V_DC / (2 L) P_{i_L i_L} > 0 for every load type and
  independent of alpha, so one h means the same band whatever the load;
* ``dwell`` m >= 1 samples: a switching waits until m samples have passed since the last
  (k_last, 0 at the start);
* ``noise_v``, ``noise_i``: the law measures v_C and i_L with additive Gaussian noise
  (:mod:`hybrid_inverter.noise`): sigma_k gains g_v n_v,k + g_i n_i,k.

u_{-1} is -sign(sigma_0) (so the first sample counts no switching).  Each variant is off at
its default (0, 1, 0) and then costs nothing: a batch compiles only the variants some of
its systems use (:class:`Variants`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["Variants", "variants_of", "k_rows", "x_rows", "k_values", "x_values",
           "make_decide", "reference_rows", "ring_rows"]


@dataclass(frozen=True)
class Variants:
    """Which variants a batch's loop carries: the longest delay, dwell/hysteresis/noise on."""

    delay: int = 0
    dwell: bool = False
    hysteresis: bool = False
    noise: bool = False

    def union(self, other: Variants) -> Variants:
        return Variants(max(self.delay, other.delay), self.dwell or other.dwell,
                        self.hysteresis or other.hysteresis, self.noise or other.noise)


def variants_of(law) -> Variants:
    """The variants a batch of law settings (:class:`~hybrid_inverter.params.Law`) needs."""
    return Variants(delay=int(np.max(law.delay)), dwell=bool(np.any(np.asarray(law.dwell) > 1)),
                    hysteresis=bool(np.any(np.asarray(law.hysteresis) > 0)),
                    noise=bool(np.any(np.asarray(law.noise_v) > 0)
                               or np.any(np.asarray(law.noise_i) > 0)))


def k_rows(n: int, v: Variants, suffix: str = "") -> tuple[str, ...]:
    """Coefficient rows: g (n), h1 and the variants' settings.  ``suffix`` names another
    parallel inverter's law (``".1"``: the second's): its own g, h1 and band; the settings
    (delay, dwell, noise) are the first's rows, shared."""
    from . import noise

    own = tuple(f"g{r}{suffix}" for r in range(n)) + (f"h1{suffix}",)
    if suffix:
        return own + ((f"band{suffix}",) if v.hysteresis else ())
    return (own + (("delay",) if v.delay else ())
            + (("dwell",) if v.dwell else ()) + (("band",) if v.hysteresis else ())
            + (noise.K_ROWS if v.noise else ()))


def ring_rows(v: Variants, suffix: str = "") -> tuple[str, ...]:
    """The delay's ring of sigma: slot s holds sigma_k of the last k = s mod D (D slots, a
    block of rows the step indexes at run time)."""
    return tuple(f"ring{s}{suffix}" for s in range(v.delay))


def x_rows(v: Variants, suffix: str = "") -> tuple[str, ...]:
    """State rows: h2 (moves with omega under droop), u_prev, the delay's ring of sigma,
    k_last, the sample's noise (the first inverter's only)."""
    from . import noise

    return ((f"h2{suffix}", f"u_prev{suffix}") + ring_rows(v, suffix)
            + ((f"k_last{suffix}",) if v.dwell else ())
            + (noise.X_ROWS if v.noise and not suffix else ()))


def k_values(v: Variants, law, g: np.ndarray, h: np.ndarray, suffix: str = "",
             i_col: int = 1) -> dict[str, np.ndarray]:
    """The coefficient rows' values (flat law settings, g ``(n, m)``-padded, h ``(n, 2)``;
    ``i_col``: the column of g on this inverter's i_L)."""
    out = {f"g{r}{suffix}": g[:, r] for r in range(g.shape[1])}
    out[f"h1{suffix}"] = h[:, 0]
    if v.hysteresis:
        out[f"band{suffix}"] = np.asarray(law.hysteresis, np.float64) * g[:, i_col]
    if suffix:
        return out
    if v.delay:
        out["delay"] = np.asarray(law.delay, np.float64)
    if v.dwell:
        out["dwell"] = np.asarray(law.dwell, np.float64)
    if v.noise:
        for name in ("noise_v", "noise_i", "seed"):
            out[name] = np.asarray(getattr(law, name), np.float64)
    return out


def x_values(v: Variants, h: np.ndarray, sigma0: np.ndarray, suffix: str = ""
             ) -> dict[str, np.ndarray]:
    """Initial state rows: every slot of the ring holds sigma_0, u_{-1} = -sign(sigma_0),
    k_last = 0."""
    out = {f"h2{suffix}": h[:, 1], f"u_prev{suffix}": np.where(sigma0 >= 0.0, -1.0, 1.0)}
    for name in ring_rows(v, suffix):
        out[name] = sigma0
    if v.dwell:
        out[f"k_last{suffix}"] = np.zeros_like(sigma0)
    if v.noise and not suffix:  # drawn at each sample before the law decides
        from . import noise

        out.update({r: np.zeros_like(sigma0) for r in noise.X_ROWS})
    return out


def reference_rows(x: dict[str, int], suffix: str = "") -> tuple[int, int]:
    """The rows (z1, z2) of the reference the law of ``suffix`` tracks: its own oscillator
    where it has one (parallel inverters, each with its own droop), else the first's."""
    return x.get(f"z1{suffix}", x["z1"]), x.get(f"z2{suffix}", x["z2"])


def make_decide(k: dict[str, int], x: dict[str, int], n: int, v: Variants, ops,
                suffix: str = ""):
    """``decide(K, X, j, kk, act) -> u``: the law at sample kk, updating its own rows.

    ``x`` holds the plant's rows ``x0 .. x{n-1}`` and the reference's ``z1``, ``z2``;
    ``suffix`` picks another parallel inverter's law (:func:`k_rows`).
    """
    where, absolute = ops.where, ops.abs
    sfx = suffix
    G = tuple(k[f"g{r}{sfx}"] for r in range(n))
    XS = tuple(x[f"x{r}"] for r in range(n))
    Z1, Z2 = reference_rows(x, sfx)
    H1, H2, UP = k[f"h1{sfx}"], x[f"h2{sfx}"], x[f"u_prev{sfx}"]
    D = v.delay
    RING = x[f"ring0{sfx}"] if D else -1  # the ring's first row (its D rows follow)
    DELAY = k["delay"] if D else -1
    ring_get, ring_set, i64, rem = ops.ring_get, ops.ring_set, ops.i64, ops.rem
    DWELL, KLAST = (k["dwell"], x[f"k_last{sfx}"]) if v.dwell else (-1, -1)
    BAND = k[f"band{sfx}"] if v.hysteresis else -1
    HYST, DW, NOISE = v.hysteresis, v.dwell, v.noise and not sfx
    NV, NI = (x["noise_v_k"], x["noise_i_k"]) if NOISE else (-1, -1)

    def _sigma(K, X, j):
        s = K[G[0], j] * X[XS[0], j]
        for r in range(1, n):
            s = s + K[G[r], j] * X[XS[r], j]
        if NOISE:  # the measured v_C and i_L
            s = s + (K[G[0], j] * X[NV, j] + K[G[1], j] * X[NI, j])
        return s - (K[H1, j] * X[Z1, j] + X[H2, j] * X[Z2, j])

    sigma_of = ops.compile(_sigma)

    def decide(K, X, j, kk, act):
        sigma = sigma_of(K, X, j)
        s = sigma
        if D:
            # slot (k - d) mod D holds sigma_{k-d} (sigma_0 while k < d: not written yet);
            # read it before sigma_k overwrites slot k mod D (the same slot where d = D)
            d = i64(K[DELAY, j])
            s = where(d > 0, ring_get(X, RING, D, rem(kk - d + D, D), j), sigma)
            at = rem(kk, D)
            ring_set(X, RING, D, at, j, where(act, sigma, ring_get(X, RING, D, at, j)))
        u = where(s >= 0.0, -1.0, 1.0)  # sign(0) = +1
        up = X[UP, j]
        if HYST:
            u = where(absolute(s) < K[BAND, j], up, u)
        if DW:
            go = (u != up) & (kk - X[KLAST, j] >= K[DWELL, j])
            u = where(go, u, up)
            X[KLAST, j] = where(act & go, kk + 0.0, X[KLAST, j])
        return u

    return sigma_of, decide

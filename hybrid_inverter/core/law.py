"""The sampled switching law (DESIGN.md 5.2), in the scalar row form: sigma and its sign.

sigma_k = B^T P e_k = g x_k - h z_k with e_k = x_k - Pi z_k of the controller's model
(g = B^T P, h = g Pi); u_k = -sign(sigma_k), sign(0) = +1.  u_{-1} is -sign(sigma_0) (so
the first sample counts no switching).  Each inverter has its own law (row suffix ``.q``).

What the law measures, the sigma it acts on and the decision it takes can each be changed
by a layer (:class:`hybrid_inverter.core.layer.Layer`): measurement noise adds a term to g x
(:mod:`hybrid_inverter.layers.noise`), a delay acts on an older sigma, hysteresis and a minimum
dwell hold the previous decision (:mod:`hybrid_inverter.layers.variants`).  :func:`make_decide`
takes them as functions; the step composes them from its layout's layers.
"""

from __future__ import annotations

import numpy as np

__all__ = ["k_rows", "x_rows", "k_values", "x_values", "make_decide", "reference_rows", "band"]


def band(h, g_iL):
    """The hysteresis band in sigma of a band of ``h`` amperes: h g_iL, g_iL = (B^T P)_{i_L}
    (the error measured as the inductor current that gives the same sigma)."""
    return np.asarray(h, np.float64) * g_iL


def k_rows(n: int, suffix: str = "") -> tuple[str, ...]:
    """Coefficient rows of inverter ``suffix``'s law (``".1"``: the second's): g (n), h1."""
    return tuple(f"g{r}{suffix}" for r in range(n)) + (f"h1{suffix}",)


def x_rows(suffix: str = "") -> tuple[str, ...]:
    """State rows: h2 (moves with omega under droop) and the previous decision u_prev."""
    return (f"h2{suffix}", f"u_prev{suffix}")


def k_values(g: np.ndarray, h: np.ndarray, suffix: str = "") -> dict[str, np.ndarray]:
    """The coefficient rows' values (g ``(n, m)``-padded, h ``(n, 2)``)."""
    out = {f"g{r}{suffix}": g[:, r] for r in range(g.shape[1])}
    out[f"h1{suffix}"] = h[:, 0]
    return out


def x_values(h: np.ndarray, sigma0: np.ndarray, suffix: str = "") -> dict[str, np.ndarray]:
    """Initial state rows: h2, and u_{-1} = -sign(sigma_0)."""
    return {f"h2{suffix}": h[:, 1], f"u_prev{suffix}": np.where(sigma0 >= 0.0, -1.0, 1.0)}


def reference_rows(x: dict[str, int], suffix: str = "") -> tuple[int, int]:
    """The rows (z1, z2) of the reference the law of ``suffix`` tracks: its own oscillator
    where it has one (parallel inverters, each with its own droop), else the first's."""
    return x.get(f"z1{suffix}", x["z1"]), x.get(f"z2{suffix}", x["z2"])


def make_decide(k: dict[str, int], x: dict[str, int], n: int, ops, suffix: str = "", *,
                term=None, sigma=None, switch=None):
    """``(sigma_of, decide)``: ``sigma_of(K, X, j)`` and ``decide(K, X, j, kk, act) -> u``,
    the law of inverter ``suffix`` at sample kk (updating the rows its filters keep).

    ``x`` holds the plant's rows ``x0 .. x{n-1}`` and the reference's ``z1``, ``z2``.
    ``term(K, X, j)`` is added to g x (what the law measures besides the state);
    ``sigma(K, X, j, kk, act, sigma, s) -> s`` gives the sigma the law acts on;
    ``switch(K, X, j, kk, act, s, u, up) -> u`` the decision from the sign's (None: none).
    """
    where = ops.where
    sfx = suffix
    G = tuple(k[f"g{r}{sfx}"] for r in range(n))
    XS = tuple(x[f"x{r}"] for r in range(n))
    Z1, Z2 = reference_rows(x, sfx)
    H1, H2, UP = k[f"h1{sfx}"], x[f"h2{sfx}"], x[f"u_prev{sfx}"]
    # (a missing hook is left out of the code, not called: numba takes no None)
    if term is None:
        def _sigma(K, X, j):
            s = K[G[0], j] * X[XS[0], j]
            for r in range(1, n):
                s = s + K[G[r], j] * X[XS[r], j]
            return s - (K[H1, j] * X[Z1, j] + X[H2, j] * X[Z2, j])
    else:
        def _sigma(K, X, j):
            s = K[G[0], j] * X[XS[0], j]
            for r in range(1, n):
                s = s + K[G[r], j] * X[XS[r], j]
            s = s + term(K, X, j)
            return s - (K[H1, j] * X[Z1, j] + X[H2, j] * X[Z2, j])

    sigma_of = _sigma

    def _sign(K, X, j, kk, act):  # u = -sign(sigma), sign(0) = +1
        return where(sigma_of(K, X, j) >= 0.0, -1.0, 1.0)

    def _filtered_sign(K, X, j, kk, act):
        s0 = sigma_of(K, X, j)
        return where(sigma(K, X, j, kk, act, s0, s0) >= 0.0, -1.0, 1.0)

    def _switched(K, X, j, kk, act):
        s = sigma_of(K, X, j)
        return switch(K, X, j, kk, act, s, where(s >= 0.0, -1.0, 1.0), X[UP, j])

    def _both(K, X, j, kk, act):
        s0 = sigma_of(K, X, j)
        s = sigma(K, X, j, kk, act, s0, s0)
        return switch(K, X, j, kk, act, s, where(s >= 0.0, -1.0, 1.0), X[UP, j])

    decide = {(False, False): _sign, (True, False): _filtered_sign,
              (False, True): _switched, (True, True): _both}[sigma is not None,
                                                            switch is not None]
    return sigma_of, decide

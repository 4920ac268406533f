"""The sampled law's variants (DESIGN.md 5.2), each a layer: a delay, hysteresis, a dwell.

In this order, on each inverter's law (:mod:`hybrid_inverter.core.law`):

* ``delay`` d >= 0 samples: the law acts on sigma_{k-d} (on sigma_0 while k < d), kept in
  a ring of D slots (D the batch's longest delay; sigma_k goes to slot k mod D after the
  law has read slot (k - d) mod D): O(1) work per sample whatever the delay (the ring is
  a block of rows, :meth:`hybrid_inverter.core.layer.Layer.blocks`);
* ``hysteresis`` h >= 0 (amperes): u_{k-1} is kept while |sigma| < h g_iL, i.e. while the
  error, measured as the inductor current that would give the same sigma, is inside a band
  of h amperes.  g_iL = (B^T P)_{i_L} = V_DC / (2 L) P_{i_L i_L} > 0 for every load type and
  independent of alpha, so one h means the same band whatever the load;
* ``dwell`` m >= 1 samples: a switching waits until m samples have passed since the last
  (k_last, 0 at the start).

Each is off at its default (0, 0, 1) and then costs nothing: a batch compiles only the
variants some of its systems use.  The settings (delay, dwell) are shared by a system's
inverters; the ring, the band and k_last are each inverter's own.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..core import law
from ..core.layer import Build, Layer

__all__ = ["Delay", "Hysteresis", "Dwell"]


@dataclass(frozen=True)
class Delay(Layer):
    """A control delay of up to ``D`` samples (each system its own d <= D)."""

    D: int = 1
    name = "delay"

    @classmethod
    def of(cls, p):
        D = int(np.max(p.law.delay))
        return cls(D) if D > 0 else None

    def union(self, other):
        return Delay(max(self.D, other.D))

    def k_rows(self, layout):
        return ("delay",)

    def x_rows(self, layout):
        return tuple(f"ring{s}{sfx}" for sfx in layout.all_suffixes for s in range(self.D))

    def blocks(self, layout):
        return tuple((f"ring0{sfx}", self.D) for sfx in layout.all_suffixes)

    def k_values(self, b: Build):
        return {"delay": np.asarray(b.p.law.delay, np.float64)}

    def x_values(self, b: Build):
        return {r: np.zeros(b.n) for r in self.x_rows(b.layout)}

    def start(self, b: Build, q, sfx, sigma0):
        return {f"ring{s}{sfx}": sigma0 for s in range(self.D)}

    def certified(self, p):
        return None, np.asarray(p.law.delay, np.float64), 0  # sigma_{k-d}: d samples older

    def make_sigma(self, layout, ops, sfx):
        where, ring_get, ring_set = ops.where, ops.ring_get, ops.ring_set
        i64, rem = ops.i64, ops.rem
        D = self.D
        RING = layout.x[f"ring0{sfx}"]  # the ring's first row (its D rows follow)
        DELAY = layout.k["delay"]

        def delayed(K, X, j, kk, act, sigma, s):
            # slot (k - d) mod D holds sigma_{k-d} (sigma_0 while k < d: not written yet);
            # read it before sigma_k overwrites slot k mod D (the same slot where d = D)
            d = i64(K[DELAY, j])
            s = where(d > 0, ring_get(X, RING, D, rem(kk - d + D, D), j), sigma)
            at = rem(kk, D)
            ring_set(X, RING, D, at, j, where(act, sigma, ring_get(X, RING, D, at, j)))
            return s

        return delayed


@dataclass(frozen=True)
class Hysteresis(Layer):
    """A hysteresis band of h amperes on the switching function."""

    name = "hysteresis"

    @classmethod
    def of(cls, p):
        return cls() if np.any(np.asarray(p.law.hysteresis) > 0) else None

    def excludes_estimate(self, p):
        return np.asarray(p.law.hysteresis) > 0

    def certified(self, p):
        return None, 0, np.asarray(p.law.hysteresis, np.float64)  # u kept inside the band

    def k_rows(self, layout):
        return tuple(f"band{sfx}" for sfx in layout.all_suffixes)

    def law_k_values(self, b: Build):
        g, lay = b.info["g"], b.layout
        h = np.asarray(b.p.law.hysteresis, np.float64)
        return {f"band{sfx}": law.band(h, g[:, q, lay.current_row(q)])
                for q, sfx in enumerate(lay.all_suffixes[:g.shape[1]])}

    def make_switch(self, layout, ops, sfx):
        where, absolute = ops.where, ops.abs
        BAND = layout.k[f"band{sfx}"]

        def hold(K, X, j, kk, act, s, u, up):
            return where(absolute(s) < K[BAND, j], up, u)

        return hold


@dataclass(frozen=True)
class Dwell(Layer):
    """A minimum dwell of m samples between two switchings."""

    name = "dwell"

    @classmethod
    def of(cls, p):
        return cls() if np.any(np.asarray(p.law.dwell) > 1) else None

    def excludes_estimate(self, p):
        return np.asarray(p.law.dwell) > 1

    def certified(self, p):
        # a blocked switching keeps the u decided at k_last, at most m - 1 samples before
        return None, np.asarray(p.law.dwell, np.float64) - 1.0, 0

    def k_rows(self, layout):
        return ("dwell",)

    def x_rows(self, layout):
        return tuple(f"k_last{sfx}" for sfx in layout.all_suffixes)

    def k_values(self, b: Build):
        return {"dwell": np.asarray(b.p.law.dwell, np.float64)}

    def x_values(self, b: Build):
        return {r: np.zeros(b.n) for r in self.x_rows(b.layout)}

    def start(self, b: Build, q, sfx, sigma0):
        return {f"k_last{sfx}": np.zeros_like(sigma0)}

    def make_switch(self, layout, ops, sfx):
        where = ops.where
        DWELL, KLAST = layout.k["dwell"], layout.x[f"k_last{sfx}"]

        def wait(K, X, j, kk, act, s, u, up):
            go = (u != up) & (kk - X[KLAST, j] >= K[DWELL, j])
            X[KLAST, j] = where(act & go, kk + 0.0, X[KLAST, j])
            return where(go, u, up)

        return wait

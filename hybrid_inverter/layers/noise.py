"""Measurement noise on the controller's samples of v_C and i_L (and of the output current
a law measures): seeded, one definition.

At sample k the controller measures v_C,k + noise_v n1 and i_L,k + noise_i n2, where
(n1, n2) are two independent standard normals drawn by the Box-Muller transform from two
uniforms in (0, 1]; the uniforms are the top 53 bits of elements 2k + 1 and 2k + 2 of the
splitmix64 sequence whose state starts at splitmix64(seed) (a counter-based generator:
the draw at sample k depends only on seed and k, not on the batch, the chunking, the block
size or the engine's loop).  A law that measures the output current (the feedforward law,
:mod:`hybrid_inverter.layers.feedforward`) measures i_o,k + noise_o n3, n3 the first normal
of counter k + 2^62 (:data:`OUTPUT_OFFSET`: a stretch of the sequence no run reaches, k
< 2^53, so n3 is independent of n1, n2, and v_C's and i_L's draws are the same with it or
without).  The noise enters the switching law (every measurement) and the online load
estimator (:mod:`hybrid_inverter.layers.estimator`); the plant and the metrics see the
true state.  Points of a sweep that share a seed share the noise sequence (common random
numbers: a map over noise levels scales the same draws); make ``seed`` an axis for
independent draws.

The hash is integer arithmetic (exact and the same everywhere); the transform uses log,
sqrt, cos and sin, whose last bits may differ between numba's and XLA's math libraries,
so engines agree on the noise to rounding, not bit for bit.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..core.layer import Layer
from ..core.step import IO_NOISE, NUMPY_OPS
from ..model.params import ParameterError

__all__ = ["X_ROWS", "K_ROWS", "make_draw", "make_normals", "splitmix64", "normals", "Noise"]

#: State rows: the noise added to this sample's measurements of v_C and i_L (and, where a
#: system's noise_o > 0, of the output current: the core's row a law that measures it reads).
X_ROWS = ("noise_v_k", "noise_i_k", IO_NOISE)
#: Coefficient rows: the three standard deviations and the seed (a whole number < 2^53).
K_ROWS = ("noise_v", "noise_i", "noise_o", "seed")
#: The counter offset of the output current's draws.
OUTPUT_OFFSET = 2**62

# splitmix64's odd constants, each as c - 2^63 (GPU compilers take no integer constant
# >= 2^63: z * c = z * (c - 2^63) + (z << 63), exact in wrapping arithmetic)
_GOLDEN = np.uint64(0x9E3779B97F4A7C15 - 2**63)
_M1 = np.uint64(0xBF58476D1CE4E5B9 - 2**63)
_M2 = np.uint64(0x94D049BB133111EB - 2**63)
_S30, _S27, _S31, _S11, _S63 = (np.uint64(s) for s in (30, 27, 31, 11, 63))
_ONE, _TWO = np.uint64(1), np.uint64(2)
_UNIT = 2.0 ** -53  # 53 bits -> [0, 1)
_HALF_UNIT = 2.0 ** -54  # centre of a bin: the uniform lies in (0, 1], never 0
_TWO_PI = 2.0 * math.pi


def splitmix64(z):
    """splitmix64's output function on uint64 (wrapping arithmetic; any array library)."""
    z = z ^ (z >> _S30)
    z = z * _M1 + (z << _S63)
    z = z ^ (z >> _S27)
    z = z * _M2 + (z << _S63)
    return z ^ (z >> _S31)


def _golden_times(c):
    """c times splitmix64's increment 0x9E3779B97F4A7C15 (wrapping)."""
    return c * _GOLDEN + (c << _S63)


def make_normals(ops):
    """``normals(seed, k)``: the two standard normals of sample ``k`` for ``seed``."""
    mix = splitmix64
    golden = _golden_times
    u64, f64, sqrt, log, cos, sin = ops.u64, ops.f64, ops.sqrt, ops.log, ops.cos, ops.sin

    def normals(seed, k):
        key = mix(u64(seed))
        c = u64(k) * _TWO
        u1 = f64(mix(key + golden(c + _ONE)) >> _S11) * _UNIT + _HALF_UNIT
        u2 = f64(mix(key + golden(c + _TWO)) >> _S11) * _UNIT + _HALF_UNIT
        r = sqrt(-2.0 * log(u1))
        a = _TWO_PI * u2
        return r * cos(a), r * sin(a)

    return normals


def normals(seed, k):
    """The standard normals (n1, n2) of samples ``k`` (NumPy; the engines draw the same)."""

    with np.errstate(over="ignore"):  # wrapping integer arithmetic, on purpose
        return make_normals(NUMPY_OPS)(np.asarray(seed, np.float64),
                                       np.asarray(k, np.int64))


def make_draw(k: dict[str, int], x: dict[str, int], ops):
    """``draw(K, X, j, kk)``: this sample's noise into the rows :data:`X_ROWS` (the output
    current's where ``x`` has its row)."""
    SV, SI, SO, SEED = (k[r] for r in K_ROWS)
    NV, NI = (x[r] for r in X_ROWS[:2])
    pair = make_normals(ops)
    if IO_NOISE not in x:

        def draw(K, X, j, kk):
            n1, n2 = pair(K[SEED, j], kk)
            X[NV, j] = K[SV, j] * n1
            X[NI, j] = K[SI, j] * n2

        return draw
    NO = x[IO_NOISE]

    def draw_output(K, X, j, kk):
        n1, n2 = pair(K[SEED, j], kk)
        X[NV, j] = K[SV, j] * n1
        X[NI, j] = K[SI, j] * n2
        n3, _ = pair(K[SEED, j], kk + OUTPUT_OFFSET)
        X[NO, j] = K[SO, j] * n3

    return draw_output

    return draw


def _noisy(p) -> np.ndarray:
    """Per system: whether any of its measurements is noisy."""
    law = p.law
    return ((np.asarray(law.noise_v) > 0) | (np.asarray(law.noise_i) > 0)
            | (np.asarray(law.noise_o) > 0))


@dataclass(frozen=True)
class Noise(Layer):
    """Measurement noise on the law's samples of v_C and i_L, and of the output current
    where the law measures it (the first inverter's only; several inverters or lines are
    refused)."""

    name = "noise"
    #: whether a system's output-current sensor is noisy (its row and draw)
    output: bool = False

    @classmethod
    def of(cls, p):
        if not np.any(_noisy(p)):
            return None
        return cls(output=bool(np.any(np.asarray(p.law.noise_o) > 0)))

    def excludes_estimate(self, p):
        return _noisy(p)

    def k_rows(self, layout):
        return K_ROWS

    def x_rows(self, layout):
        return X_ROWS if self.output else X_ROWS[:2]

    def check(self, b):
        if np.any(b.info["several"] & _noisy(b.p)):
            raise ParameterError("noise_v, noise_i, noise_o are out of range with "
                                 "n_inverters >= 2 or a line: they must be 0")
        measures = np.zeros(b.n, bool)
        for layer in b.layout.layers:
            measures |= np.asarray(layer.measures_output_current(b.p), bool)
        if np.any((np.asarray(b.p.law.noise_o) > 0) & ~measures):
            raise ParameterError("noise_o is out of range with a law that measures no output "
                                 "current (the paper's law): it must be 0, or controller = "
                                 "feedforward")

    def k_values(self, b):
        return {name: np.asarray(getattr(b.p.law, name), np.float64) for name in K_ROWS}

    def x_values(self, b):
        return {r: np.zeros(b.n) for r in self.x_rows(b.layout)}

    def make_measure(self, layout, ops):
        draw = make_draw(layout.k, layout.x, ops)

        def measure(K, X, E, j, kk):
            draw(K, X, j, kk)

        return measure

    def make_measure_term(self, layout, ops, sfx):
        if sfx:  # the first inverter's measurement only
            return None
        G0, G1 = layout.k["g0"], layout.k["g1"]
        NV, NI = (layout.x[r] for r in X_ROWS[:2])

        def term(K, X, j):  # the law's g on the measured v_C and i_L
            return K[G0, j] * X[NV, j] + K[G1, j] * X[NI, j]

        return term

"""A law that needs no load model (DESIGN.md 5.6): the measured output current as the
current reference.

The paper's law needs the load to form its current reference (its Pi has 1/R).  With the
output current i_o measured at the samples like v_C and i_L, take

    i_r = C v_r' + i_o = omega C z_2 + i_o,   e = [v_C - z_1, i_L - i_r],
    sigma = lambda e_1 + e_2,   u = -sgn(sigma),   lambda = C / tau.

Then e_2 = C e_1' whatever the load, so on the surface sigma = 0 the voltage error decays
as e_1' = -e_1 / tau, for any load: tau is the law's one parameter (``tau``, default 1 ms,
about a third of the 60 Hz period over 2 pi; the reaching condition in the docs' theory page
says how small it may be).  The load enters only through the measured i_o.

In the step's row form it is the law's sigma = g x - h z + term with g = [lambda, 1, 0, ..],
h = [lambda, omega C] and the term -i_o (the output current the step computes at the
sample, i_L - C v_C', exact for every load type and mode): the measurement noise on v_C
and i_L (:mod:`hybrid_inverter.layers.noise`) enters through g as for the paper's law
(lambda n_v + n_i), the output current's sensor's noise (``noise_o``) through the term
(the sensor reads i_o + noise_o n_o), and a delay acts on the sampled sigma, output current
included.  What the law leaves of the paper's
controller: nothing; its model (R_hat, ...) is not used.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..core.layer import Build, Layer
from ..core.step import IO_NOISE, VDOT
from ..model.params import ParameterError
from ..util.status import Status

__all__ = ["Feedforward", "FEEDFORWARD"]

#: The value of the parameter ``controller`` that selects this law.
FEEDFORWARD = 1


def on(p) -> np.ndarray:
    """Per system of flat parameters: whether it runs the feedforward law."""
    return np.asarray(p.controller.controller) == FEEDFORWARD


@dataclass(frozen=True)
class Feedforward(Layer):
    """The feedforward law: the current reference from the measured output current."""

    name = "feedforward"

    @classmethod
    def of(cls, p):
        return cls() if np.any(on(p)) else None

    def k_rows(self, layout):
        return ("ff",)

    def needs_output_current(self, layout):
        return True  # the law measures it at every sample

    def check(self, b: Build) -> None:
        ff = on(b.p)
        if np.any(ff & b.info["several"]):
            raise ParameterError("controller = feedforward is out of range with n_inverters "
                                 ">= 2 or a line: the law is for one half-bridge")
        if np.any(ff & (np.asarray(b.p.controller.estimator) == 1)):
            raise ParameterError("estimator = on is out of range with controller = "
                                 "feedforward: the law needs no load model to estimate")
        if b.p.droop is not None and np.any(ff):
            raise ParameterError("controller = feedforward is out of range with the droop "
                                 "layer (k_p, k_q, ...): its reference current does not "
                                 "follow the droop's frequency yet")

    def k_values(self, b: Build) -> dict[str, np.ndarray]:
        ff = on(b.p)
        lam = np.asarray(b.p.plant.C, np.float64) / np.asarray(b.p.controller.tau, np.float64)
        out = {"ff": ff.astype(np.float64)}
        for r in range(b.layout.n):  # g = [lambda, 1, 0, ...]
            own = lam if r == 0 else np.ones(b.n) if r == 1 else np.zeros(b.n)
            out[f"g{r}"] = np.where(ff, own, b.K[f"g{r}"])
        out["h1"] = np.where(ff, lam, b.K["h1"])
        return out

    def x_values(self, b: Build) -> dict[str, np.ndarray]:
        ff = on(b.p)
        wC = np.asarray(b.p.reference.omega, np.float64) * np.asarray(b.p.plant.C)
        return {"h2": np.where(ff, wC, b.X["h2"])}

    def measures_output_current(self, p):
        return on(p)

    def make_measure_term(self, layout, ops, sfx):
        if sfx:
            return None
        FF, C0 = layout.k["ff"], layout.k["C0"]
        X1, VD = layout.x["x1"], layout.x[VDOT]
        if IO_NOISE not in layout.x:  # a noise-free sensor

            def term(K, X, j):  # -i_o = C v_C' - i_L, the sampled output current
                return K[FF, j] * (K[C0, j] * X[VD, j] - X[X1, j])

            return term
        NO = layout.x[IO_NOISE]

        def noisy(K, X, j):  # the sensor's reading: i_o + its noise
            return K[FF, j] * (K[C0, j] * X[VD, j] - X[X1, j] - X[NO, j])

        return noisy

    def excludes_estimate(self, p):
        return on(p)  # the phasor estimate is the paper's law's

    def finish_state(self, f) -> None:
        # Theorem 1 is the paper's law's: for this one the needed duty V_m ||Gamma|| is
        # still necessary, but no theorem says it suffices (DESIGN.md 5.6)
        ff = on(f.p)
        status = np.asarray(f.ctx["theory_status"])
        f.ctx["theory_status"] = np.where(ff & (status == Status.OK), Status.NOT_COVERED,
                                          status).astype(np.int8)

    @classmethod
    def summary(cls, s, g):
        if s.get("controller") != "feedforward":
            return []
        return [f"law: feedforward (the measured output current as the current reference, "
                f"tau = {s['tau']:g} s, lambda = C / tau = {s['C'] / s['tau']:g} A/V; the "
                "controller's model is not used)"]

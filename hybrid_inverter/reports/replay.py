"""The error of deciding a piecewise-linear load's mode at the samples, measured.

The simulator decides a nonlinear load's mode (the rectifier's diodes: conducting one way,
the other, or blocking) from the sampled state, like the switch, and holds it over the
interval (:attr:`hybrid_inverter.model.plant.Load.modes`).  The circuit changes mode when
its guard crosses, inside an interval.  :func:`replay` feeds the switch sequence a run
recorded through the same circuit with the mode changes located in continuous time: exact
exponentials between events, each event found by bracketing on sub-steps and Brent's
method to 1e-14 of the interval.  With the switch sequence fixed the two differ only by
where the modes change, so :func:`mode_error` measures that error alone, as a function of
f_s (ngspice, :mod:`hybrid_inverter.reports.spice`, also resolves the diodes, but its
diode model's drop and its switch's timing set a floor above this error).

A mode change delayed by delta < dt starts or stops a current that passes through zero
there, so the charge it misplaces is of order delta^2: the error should fall like 1 / f_s^2.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from ..model import circuits
from ..model import plant as plant_mod
from ..model.params import Params
from ..sim.simulate import simulate

__all__ = ["replay", "mode_error"]

#: Sub-steps per interval on which a guard's crossing is bracketed.
SUB_STEPS = 8


def _flow(A, b, tau):
    """x -> e^{A tau} x + (int_0^tau e^{A s} ds) b, as one (n + 1) x (n + 1) matrix."""
    from scipy.linalg import expm  # (heavy: not at import, the CLI's --help imports this)

    n = A.shape[0]
    M = np.zeros((n + 1, n + 1))
    M[:n, :n] = A
    M[:n, n] = b
    return expm(M * tau)


def replay(params: Params, u: np.ndarray, x0: np.ndarray) -> np.ndarray:
    """The states at every sample of one system of ``params`` under the switch sequence
    ``u`` (u[k] held over [t_k, t_k+1)), from ``x0``, with the load's mode changes located
    in continuous time.  Returns ``(len(u) + 1, n)``."""
    p = params.flat()
    load = plant_mod.LOADS[int(p.plant.load[0])]
    dt = 1.0 / float(p.run.f_s[0])
    h = dt / SUB_STEPS
    # a guard that looks one step ahead (the line current of rectifier_ls) looks one
    # sub-step ahead here
    values = {**circuits.circuit_values(p, np.arange(1), hat=False), "dt": np.array([h])}
    A0, B0 = plant_mod.circuit(load, values)
    modes = [(A0[0], B0[0], np.zeros(load.n), None, None)]
    modes += [(A[0], B[0], F[0], c[0], float(np.ravel(d)[0]))
              for A, B, F, c, d in plant_mod.pieces(load, values)]
    resets = ((),) + (tuple(load.resets) or ((),) * (len(modes) - 1))

    def enter(x, m):  # a mode that sets states to 0 (a diode's current where it turned off)
        if resets[m]:
            x = x.copy()
            x[list(resets[m])] = 0.0
        return x

    def mode_of(x):
        return int(plant_mod.mode_of(modes[1:], x))

    cache: dict[tuple[int, float], np.ndarray] = {}

    def step(x, m, uk, tau):
        A, B, F, _, _ = modes[m]
        if tau == h:
            key = (m, uk)
            if key not in cache:
                cache[key] = _flow(A, B * uk + F, h)
            E = cache[key]
        else:
            E = _flow(A, B * uk + F, tau)
        return E[:-1, :-1] @ x + E[:-1, -1]

    x = np.asarray(x0, np.float64).copy()
    out = np.empty((len(u) + 1, load.n))
    out[0] = x
    m = mode_of(x)
    for k, uk in enumerate(np.asarray(u, np.float64)):
        for _ in range(SUB_STEPS):
            left = h
            while left > 0:
                y = step(x, m, uk, left)
                new = mode_of(y)
                if new == m:
                    x, left = y, 0.0
                    continue
                # the guard that crossed: the old mode's where it no longer holds, else
                # the new mode's (one before it in the order began to hold)
                leaving = m and not modes[m][3] @ y > modes[m][4]
                guard = modes[m] if leaving or not new else modes[new]

                def g(tau, x=x, m=m, uk=uk, guard=guard):
                    return guard[3] @ step(x, m, uk, tau) - guard[4]

                g0, g1 = g(0.0), g(left)
                if np.sign(g0) == np.sign(g1):  # (at the start already: no bracket)
                    tau = 0.0
                else:
                    from scipy.optimize import brentq  # (heavy: see _flow)

                    tau = brentq(g, 0.0, left, xtol=1e-14 * dt, rtol=1e-15)
                x = step(x, m, uk, tau) if tau > 0 else x
                left -= tau
                m = new
                x = enter(x, m)
                if tau == 0.0:  # take the sub-step in the new mode
                    x, left = step(x, m, uk, left), 0.0
                    m = mode_of(x)
                    x = enter(x, m)
        out[k + 1] = x
    return out


def mode_error(params: Params | None = None, rates=(1e6, 5e5, 2e5, 1e5, 5e4), *,
               t_end: float = 0.02) -> dict[str, Any]:
    """At each sampling rate: the simulator's trace of one system against :func:`replay`
    of its own switch sequence (max |v_C difference| and of every load state), and the
    least-squares slope of log max |v_C difference| against log f_s (-2 for 1 / f_s^2)."""
    if params is None:
        params = Params.create(load="rectifier")
    base = {k: float(v) for k, v in params.as_dict().items() if k not in ("f", "f_s", "t_end")}
    rows = []
    for f_s in rates:
        p = Params.create({**base, "f_s": float(f_s), "t_end": t_end})
        tr = simulate(p, save_every=1).trace
        load = plant_mod.LOADS[int(np.asarray(p.plant.load))]
        names = ["v_C", "i_L", *load.states]
        ours = np.stack([np.asarray(tr[name].values, np.float64) for name in names], axis=-1)
        exact = replay(p, np.asarray(tr["u"].values)[:-1], ours[0])
        diff = np.abs(exact - ours)
        rows.append({"f_s": float(f_s), "n_steps": int(p.n_steps),
                     **{f"max_abs_{name}_difference": float(diff[:, i].max())
                        for i, name in enumerate(names)}})
    out: dict[str, Any] = {"load": load.name, "t_end": t_end, "runs": rows}
    if len(rows) >= 2:
        y = np.log([max(r["max_abs_v_C_difference"], 1e-300) for r in rows])
        out["slope_v_C"] = float(np.polyfit(np.log([r["f_s"] for r in rows]), y, 1)[0])
    return out

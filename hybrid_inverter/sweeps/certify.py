"""Certificate maps over a sweep grid, stored beside the simulation (``certify --spec``).

One SDP per distinct controller model (:class:`hybrid_inverter.analysis.certify.LyapunovSDP`),
the plant check per point; the maps are variables of the sweep's store.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from ..analysis.band import band_bound
from ..analysis.band_dp import band_dp
from ..analysis.certify import DEFAULT_SOLVER, RESIDUAL_TOL, CertifyError, LyapunovSDP, sampled_P
from ..analysis.robust_floor import robust_floor
from ..model import circuits, plant, theory
from ..model.circuits import circuit_values, model_is_plant, plant_margin
from ..model.params import HAT_OF, ParameterError, Params
from ..sim import engines, program
from ..sweeps.sweep import DEFAULT_CHUNK_POINTS, SweepError, SweepStore, chunk_shape_for

__all__ = ["CERTIFICATE_VARIABLES", "certify_sweep", "certify_sampled"]

#: Variables added to a sweep store by :func:`certify_sweep`.
CERTIFICATE_VARIABLES = {
    "certified_P": ("bool", "the SDP certifies P of the model: A^T P + P A = -alpha I"),
    "certificate_relative_difference": ("f8", "||P_sdp - P_ref|| / ||P_ref|| (P_ref: the closed "
                                        "form for the R load, else the Lyapunov solution)"),
    "certified_plant": ("bool", "A^T P_hat + P_hat A < 0 for the plant's A (P_hat: the model's)"),
    "certified_stable": ("bool", "Theorem 1 holds by certificate: P and the plant certified, "
                                 "model = plant, predicted margin < 1"),
}


def certify_sweep(spec, out, *, solver: str = DEFAULT_SOLVER) -> dict[str, Any]:
    """Certify every grid point of ``spec`` and store the maps beside the simulation.

    One SDP per distinct controller model (load type, V_DC, the model's values R_hat ...
    and alpha), re-solved through the same DPP problem per state count; the
    plant check A(R)^T P_hat + P_hat A(R) < 0 is an eigenvalue
    test per point.  The store at ``out`` is created when missing (its simulation variables
    then stay "not computed" until ``sweep`` fills them).
    """

    if spec.inverters > 1 or spec.lines:
        raise CertifyError("--spec: certificate maps are one inverter's (n_inverters >= 2 or "
                           "a line in the spec); certify a parallel circuit point by point: "
                           "certify --set n_inverters=...")
    store = SweepStore(out)
    # never deletes: a store, or an empty or new folder, and nothing else
    store.check_usable_or_busy(replacing=False)
    with store.lock():
        kind = store.kind()
        if kind == "legacy":
            raise SweepError(f"{store.shown} was written by hybrid_inverter < 0.2: compute it "
                             "again with 'sweep --overwrite' first")
        if kind == "store":
            if store.group().attrs["spec"] != spec.canonical_json():
                raise SweepError(f"{store.shown} holds results of a different spec: choose "
                                 "another --out")
        else:
            store.create(spec, chunk_shape_for(spec.shape, DEFAULT_CHUNK_POINTS),
                         engines.resolve("auto"))
        return _certify_into(store, spec, solver)


def _certify_into(store, spec, solver: str) -> dict[str, Any]:

    model_names = (*HAT_OF, "alpha")
    p = spec.params().flat()
    ctl, pl = p.controller, p.plant
    models = np.stack([pl.load, pl.V_DC] + [getattr(ctl, h) for h in model_names], axis=1)
    unique, inverse = np.unique(models, axis=0, return_inverse=True)
    sdp = LyapunovSDP(solver)
    cert_u = np.zeros(len(unique), bool)
    diff_u = np.full(len(unique), np.nan)
    for j, row in enumerate(unique):
        hats = dict(zip(model_names, row[2:], strict=True))
        one = Params.create({"load": row[0], "V_DC": row[1], **hats,
                             **{HAT_OF[h]: v for h, v in hats.items() if h != "alpha"}})
        r = sdp.solve_params(one)
        cert_u[j] = r.certified
        diff_u[j] = np.nan if r.relative_difference is None else r.relative_difference
    inverse = inverse.reshape(-1)
    certified_P = cert_u[inverse]
    plant_ok = np.zeros(inverse.shape, bool)
    for load, idx in plant.groups(pl.load):
        A, _ = plant.circuit(load, circuit_values(p, idx, hat=False))
        A_h, _ = plant.circuit(load, circuit_values(p, idx, hat=True))
        stable = theory.hurwitz(A_h)
        P = theory.lyapunov(np.where(stable[:, None, None], A_h, -np.eye(load.n)),
                            np.asarray(ctl.alpha)[idx])
        M = np.swapaxes(A, -1, -2) @ P + P @ A
        plant_ok[idx] = stable & (np.linalg.eigvalsh(M)[:, -1] < 0)
    margin, theory_status = plant_margin(p, np.asarray(p.reference.V_m),
                                         np.asarray(p.reference.omega))
    applies = theory_status == 0
    matched = model_is_plant(p)
    stable = certified_P & plant_ok & matched & applies & (np.nan_to_num(margin, nan=2.0) < 1.0)
    values = {"certified_P": certified_P, "certificate_relative_difference": diff_u[inverse],
              "certified_plant": plant_ok, "certified_stable": stable}
    group = store.group("r+")
    dims = list(spec.axes)
    for name, (dtype, desc) in CERTIFICATE_VARIABLES.items():
        if name not in group:
            group.create_array(name, shape=spec.shape, chunks=spec.shape, dtype=dtype,
                               dimension_names=dims, attributes={"units": "1",
                                                                 "long_name": desc})
        group[name][...] = values[name].reshape(spec.shape)
    group.update_attributes({"certificate_solver": sdp.solver,
                             "certificate_residual_tol": RESIDUAL_TOL})
    store.record_certificates(list(CERTIFICATE_VARIABLES))
    store.consolidate()
    return {"n_points": spec.n_points, "n_unique": int(len(unique)), "solver": sdp.solver,
            "n_P_certified": int(certified_P.sum()), "n_plant_certified": int(plant_ok.sum()),
            "n_certified_stable": int(stable.sum()),
            "max_relative_difference": float(np.nanmax(diff_u)) if len(diff_u) else math.nan}




# -- the certified bound of the sampled law, one system (certify --sampled) -----------------

def _not_covered(p, layout) -> str:
    """Why the certified bound does not apply to one system (flat ``p``)."""
    if bool(circuits.has_lines(p)[0]):
        return "lines to the load: the argument is for inverters on one node"
    if circuits.is_parallel(p) and int(np.asarray(p.parallel.coordination).reshape(-1)[0]) != 1:
        return ("the decentralised law: each bridge decides on its own model, which the "
                "argument (one W for the whole circuit) does not cover")
    load = plant.LOADS[int(p.plant.load[0])]
    if not load.covered:
        return f"load = {load.name}: no theorem covers it (R, RL, RLC)"
    if not bool(model_is_plant(p)[0]):
        return "the controller's model is not the plant (R_hat and the model's values)"
    for layer in layout.layers:
        ex = layer.certified(p)[0]
        if ex is not None and bool(np.any(ex)):
            return f"{layer.name}: the argument does not cover it"
    return "the plant has no controller (not Hurwitz, or the regulator equations singular)"


def certify_sampled(params, *, solver: str = DEFAULT_SOLVER, floor: bool = True,
                    eta: float = 0.01, dp: bool = True,
                    slow_feedback: bool = False) -> dict[str, Any]:
    """The certified ultimate bound of the sampled law for one system (``certify
    --sampled``): the theorem of :mod:`hybrid_inverter.model.certificate` with the law's P
    (what the ``certified_error_sampled`` metric is), sharpened by a P chosen by an SDP
    (:func:`hybrid_inverter.analysis.certify.sampled_P`) and, for the plain law, the
    quasi-sliding band's theorem (:func:`hybrid_inverter.analysis.band.band_bound`) with,
    where ``dp``, its refinement by the rotation's worst case
    (:func:`hybrid_inverter.analysis.band_dp.band_dp`, often the sharpest: tens of
    seconds; ``error`` is the least of them), the time to come within
    sqrt(1 + ``eta``) of it from the run's initial error, its ingredients, and with
    ``floor`` the witness below which no bound of this kind can go
    (:func:`hybrid_inverter.analysis.robust_floor.robust_floor`, the plain law only).

    ``status``: "certified" (a finite bound below V_m), "vacuous" (a finite bound, at or
    above V_m: it bounds the error, it says nothing of tracking), "not certified" (the
    argument gives no bound; ``reason`` says why) or "not covered" (it does not apply)."""
    p = params.flat()
    if int(np.size(p.run.f_s)) != 1:
        raise CertifyError("--sampled certifies one system: give scalar parameters")
    prog = program.build(params)
    V_m = float(p.reference.V_m[0])
    load = plant.LOADS[int(p.plant.load[0])]
    shown: dict[str, Any] = {"load": load.name}
    values = circuit_values(p, [0], hat=False)
    shown.update({k: float(np.asarray(values[k]).reshape(-1)[0])
                  for k in ("R", "L", "C", "V_DC", "r_L", *load.values)})
    shown.update({"V_m": V_m, "f": float(p.reference.omega[0]) / (2 * math.pi),
                  "f_s": float(p.run.f_s[0])})
    shown.update({k: float(np.asarray(getattr(p.law, k)).reshape(-1)[0])
                  for k in ("delay", "dwell", "hysteresis")})
    out: dict[str, Any] = {"parameters": shown, "V_m": V_m}
    if not prog.info["certificates"]:
        return {**out, "status": "not covered", "reason": _not_covered(p, prog.layout),
                "error": None}
    _, A, B, P, K, b = prog.info["certificates"][0]
    W0 = float(prog.info["certified_W0"][0])
    ingredients = {"u_bar": b.u_bar[0].tolist(), "T": float(b.T[0]),
                   "band": b.band[0].tolist(), "eps": b.eps[0].tolist(),
                   "c0": b.c0[0].tolist(), "lambda": b.lam[0].tolist(),
                   "mu": float(b.mu[0]), "c": float(b.c[0]), "gamma": float(b.gamma[0]),
                   "P": P[0].tolist(), "W0": W0}
    out["ingredients"] = ingredients
    error = float(b.error[0])
    if not np.isfinite(error):
        worst = float(b.u_bar[0].max())
        reason = (f"V_m ||Gamma|| = {worst:.4g} >= 1: the bridge cannot give the input "
                  "the reference needs" if not worst < 1 else
                  f"no finite bound in float64 (decision age T = {b.T[0]:.3g} s)")
        return {**out, "status": "not certified", "reason": reason, "error": None}
    sharp = sampled_P(A[0], B[0], P[0], K[0], b.u_bar[0], float(b.T[0]), b.band[0],
                      solver=solver)
    try:  # the quasi-sliding band's theorem (the plain law only), and its DP refinement
        b_band = band_bound(params)
        band = b_band.to_dict()
        dp = band_dp(params, band=b_band, slow_feedback=slow_feedback).to_dict() if dp else {
            "status": "not computed", "reason": "dp=False", "error": np.inf}
    except ParameterError as exc:
        band = {"status": "not covered", "reason": str(exc), "error": np.inf}
        dp = dict(band)
    best = min(error, sharp.error, band["error"], dp["error"])
    by = ("the DP" if best == dp["error"] else "the band" if best == band["error"]
          else "the SDP's P" if best == sharp.error else "the law's P")
    out.update(status="certified" if best < V_m else "vacuous",
               reason=None if best < V_m else
               f"the bound {best:.4g} V is not below V_m = {V_m:.4g} V",
               error=best, best_by=by, law_error=error, sdp=sharp.to_dict(),
               band={**band, "error": band["error"] if np.isfinite(band["error"]) else None},
               dp={**dp, "error": dp["error"] if np.isfinite(dp["error"]) else None},
               entry_time=float(b.entry(W0, eta)[0]), eta=eta)
    if floor:
        try:
            fl = robust_floor(params)
            out["floor"] = {"floor": fl.floor, "t_end": fl.t_end, "w_max": fl.w_max}
        except ParameterError as exc:
            out["floor"] = {"floor": None, "reason": str(exc)}
    return out

"""Certificate maps over a sweep grid, stored beside the simulation (``certify --spec``).

One SDP per distinct controller model (:class:`hybrid_inverter.analysis.certify.LyapunovSDP`),
the plant check per point; the maps are variables of the sweep's store.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from ..analysis.certify import DEFAULT_SOLVER, RESIDUAL_TOL, CertifyError, LyapunovSDP
from ..model import plant, theory
from ..model.circuits import circuit_values, model_is_plant, plant_margin
from ..model.params import HAT_OF, Params
from ..sim import engines
from ..sweeps.sweep import DEFAULT_CHUNK_POINTS, SweepError, SweepStore, chunk_shape_for

__all__ = ["CERTIFICATE_VARIABLES", "certify_sweep"]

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



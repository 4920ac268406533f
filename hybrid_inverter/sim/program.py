"""A program: plant + law + reference + metrics + layers, as an engine executes it.

:func:`build` turns validated parameters into the rows of :mod:`hybrid_inverter.core.step`
(``K``, ``X``, ``E``), solving the theory for the controller's model on the way
(:mod:`hybrid_inverter.model.theory`), then asks each layer of the layout
(:class:`hybrid_inverter.core.layer.Layer`, :data:`hybrid_inverter.layers.LAYERS`) for its rows;
:func:`finish` turns the rows after the last sample into the metrics of
:mod:`hybrid_inverter.core.metrics` and the layers' results.  It names no layer: it iterates
over the layout's.  Engines (:mod:`hybrid_inverter.sim.engines`) only advance the rows.

Systems of a batch may have different load types: the program carries the largest n, and
a smaller plant's extra states have zero rows and columns in A_d, B_d and g (they stay 0).
A point whose controller cannot be built (its model is not Hurwitz, or its regulator
equations are singular) never runs: its status says why and its metrics are NaN.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ..core import law as law_mod
from ..core import metrics as metrics_mod
from ..core import step as step_mod
from ..core.layer import Build, Finish
from ..core.step import E_ROWS, END, K_PREV, K_WIN, NUMPY_OPS, Layout, Rows
from ..layers import LAYERS
from ..model import certificate, circuits, discretize, theory
from ..model import plant as plant_mod
from ..model.circuits import circuit_values, model_is_plant, plant_margin
from ..model.discretize import period_exact, period_samples
from ..model.params import ParameterError, Params, map_leaves
from ..util.status import Status

__all__ = ["Program", "layout_of", "build", "redesign", "output_current",
           "window_start", "finish", "window_rows", "refuse_uncontrolled", "circuit_values",
           "model_is_plant", "plant_margin", "INT64_MAX"]

INT64_MAX = np.iinfo(np.int64).max


@dataclass(frozen=True)
class Program:
    """The rows of a flat batch of ``n`` systems, and what :func:`finish` needs.

    Attributes:
        layout: the rows' names (:class:`~hybrid_inverter.core.step.Layout`).
        K, X, E: ``(len(layout.k_rows), n)``, ``(len(layout.x_rows), n)`` float64 and
            ``(3, n)`` int64 (see :data:`hybrid_inverter.core.step.E_ROWS`).
        n_end: each system's last sample N.
        M: each system's control period in samples (1 without a layer that has a control
            hook).
        info: per-system values for the results (theory, the i_L row of Pi, ...).
    """

    layout: Layout
    K: np.ndarray
    X: np.ndarray
    E: np.ndarray
    n_end: np.ndarray
    M: np.ndarray
    info: dict[str, Any] = field(default_factory=dict)

    @property
    def n(self) -> int:
        return int(self.n_end.shape[0])

    def x(self, name: str) -> np.ndarray:
        """The state row ``name``."""
        return self.X[self.layout.x[name]]

    def k(self, name: str) -> np.ndarray:
        """The coefficient row ``name``."""
        return self.K[self.layout.k[name]]

    def replace(self, **changes) -> Program:
        return dataclasses.replace(self, **changes)


def layout_of(params: Params, metrics=None) -> Layout:
    """The layout a batch needs: the largest plant, its inverters and lines, the metrics
    and the layers of :data:`hybrid_inverter.layers.LAYERS` its systems use."""
    p = params.flat()
    n = max(load.n for load, _ in plant_mod.groups(p.plant.load))
    inverters = int(circuits.counts(p).max())
    lines = bool(np.any(circuits.has_lines(p)))
    layers = tuple(layer for kind in LAYERS if (layer := kind.of(p)) is not None)
    modes = max(load.n_modes for load, _ in plant_mod.groups(p.plant.load))
    return Layout(n=n + inverters - 1 + (2 * inverters if lines else 0),
                  metrics=tuple(metrics) if metrics is not None else metrics_mod.DEFAULT,
                  inverters=inverters, lines=lines, layers=layers, modes=modes,
                  zeros=_zeros(p, n) if inverters == 1 and not lines else (),
                  mode_zeros=_mode_zeros(p, n, modes) if inverters == 1 and not lines else ())


def _pattern(load) -> np.ndarray:
    return load.pattern() if load.pattern is not None else np.ones((load.n, load.n), bool)


def _mode_zeros(p: Params, n: int, modes: int) -> tuple[tuple[int, int, int], ...]:
    """The entries of the modes after mode 0 zero for every system: in the A_d of mode m
    (``(m, r, c)``) and in its guard (``(m, -1, c)``); a load without mode m has none."""
    out = []
    loads = [load for load, _ in plant_mod.groups(p.plant.load)]
    for m in range(1, modes):
        nonzero = np.zeros((n, n), bool)
        guard = np.zeros(n, bool)
        for load in loads:
            if load.n_modes > m:
                nonzero[:load.n, :load.n] |= _pattern(load)
                guard[:load.n] = True
        out += [(m, int(r), int(c)) for r, c in zip(*np.nonzero(~nonzero), strict=True)]
        out += [(m, -1, int(c)) for c in np.nonzero(~guard)[0]]
    return tuple(sorted(out))


def _zeros(p: Params, n: int) -> tuple[tuple[int, int], ...]:
    """The A_d entries zero for every load of the batch (:attr:`Load.pattern`; a smaller
    load's padding counts as zero): the step leaves out their terms."""
    nonzero = np.zeros((n, n), bool)
    for load, _ in plant_mod.groups(p.plant.load):
        nonzero[:load.n, :load.n] |= _pattern(load)
    if nonzero.all():
        return ()
    return tuple((int(r), int(c)) for r, c in zip(*np.nonzero(~nonzero), strict=True))


def _discretize(A, B, f_s, omega):

    dt = 1.0 / f_s
    return discretize.zoh(A, B, dt), discretize.rotation(omega, dt)


def build(params: Params, *, layout: Layout | None = None, metrics=None) -> Program:
    """The program of a batch (flattened), ready for an engine.

    The core's rows (the plant, each inverter's law, the reference, the metrics), then each
    layer's (:class:`hybrid_inverter.core.layer.Layer`: its checks, rows and values), then each
    law's start from its sigma_0.

    Args:
        params: validated parameters (any batch shape; flattened here).
        layout: run with this layout (it must cover the batch's); default: the batch's own.
        metrics: loop metrics to compute (names of :data:`hybrid_inverter.core.metrics.LOOP`).
    """
    if layout is not None and metrics is None:
        metrics = layout.metrics
    own = layout_of(params, metrics)
    if layout is None:
        layout = own
    elif layout.union(own) != layout:
        raise ValueError("the layout does not cover this batch")
    p = params.flat()
    n = int(np.size(p.run.f_s))
    ns = layout.n
    NQ = layout.inverters
    counts = circuits.counts(p)
    lines = circuits.has_lines(p)
    several = (counts > 1) | lines
    b = Build(p=p, n=n, layout=layout, K={}, X={},
              info={"counts": counts, "lines": lines, "several": several})
    for layer in layout.layers:
        layer.check(b)
    if layout.parallel:
        _refuse_with_parallel(p, several)
    if layout.lines:
        circuits.check_lines(p)
    V_m = np.asarray(p.reference.V_m)
    uncovered = np.zeros(n, bool)  # where a layer leaves the sampled-data estimate
    for layer in layout.layers:
        ex = layer.excludes_estimate(p)
        if ex is not None:
            uncovered |= np.broadcast_to(ex, (n,))
    cert = _certified(p, layout, n)
    f = _Fill.empty(n, layout)
    for load, idx in plant_mod.groups(p.plant.load):
        for N in np.unique(counts[idx]):
            for line in (False, True):
                at = idx[(counts[idx] == N) & (lines[idx] == line)]
                if at.size and (N > 1 or line):
                    _build_parallel(p, load, int(N), line, at, layout, f, cert)
                elif at.size:
                    _build_one(p, load, at, layout, f, uncovered, cert)
    f.apply_mirrors()
    Ad, Bd, g, h, cos, sin = f.Ad, f.Bd, f.g, f.h, f.cos, f.sin
    for r, c in layout.zeros:  # the terms the step leaves out must be zero (exactly)
        if np.any(Ad[:, r, c] != 0):
            raise AssertionError(f"A_d[{r}, {c}] is not zero where the layout leaves it out")
    theory_status, model_status = f.theory_status, f.model_status
    K = b.K
    for r in range(ns):
        K[f"Bd{r}"] = Bd[:, r, 0]
        for c in range(ns):
            K[f"Ad{r}_{c}"] = Ad[:, r, c]
    for q, sfx in enumerate(layout.all_suffixes):
        if q:
            K.update({f"Bd{r}{sfx}": Bd[:, r, q] for r in range(ns)})
        K.update(law_mod.k_values(g[:, q], h[:, q], sfx))
    if layout.output_current:  # each inverter's C, and v_C' (the continuous A's first row)
        C = circuits.present(p, "C", counts, NQ)
        K.update({f"C{q}": C[:, q] for q in range(NQ)})
        if not layout.lines:
            K.update({f"dv{r}": f.A0[:, r] for r in range(ns)})
    if layout.modes > 1:
        K.update(_mode_rows(p, layout, f.pieces))
    K["cos"], K["sin"] = cos, sin  # (not rows: what a layer's values start from)
    X = b.X
    X.update({f"x{r}": np.zeros(n) for r in range(ns)})
    X["x0"] = np.array(p.run.v_C0, np.float64)
    X["x1"] = np.array(p.run.i_L0, np.float64)
    for load, idx in plant_mod.groups(p.plant.load):  # the load's states' initial values
        for r, name in enumerate(load.initial):
            value = np.broadcast_to(np.asarray(getattr(p.run, name), np.float64), (n,))
            X[f"x{2 + r}"][idx] = value[idx]
        if load.start is not None:  # its sources, at t = 0
            for r, value in enumerate(load.start(p, idx, 0.0).T):
                X[f"x{2 + r}"][idx] = value
    for q in range(1, NQ):  # every parallel inverter starts at v_C0, i_L0
        X[f"x{layout.current_row(q)}"] = np.where(counts > q, p.run.i_L0, 0.0)
        if layout.lines:
            X[f"x{layout.voltage_row(q)}"] = np.where(counts > q, p.run.v_C0, 0.0)
    if layout.lines:  # the RLC load's own node starts at v_C0 (lines start at 0 A)
        X[f"x{layout.load_voltage_row}"] = np.array(p.run.v_C0, np.float64)
    on_ref = np.asarray(p.run.start) == 1  # x(0) = Pi z(0), z(0) = (0, V_m)
    if np.any(on_ref):
        bad = on_ref & ~np.all(np.isfinite(f.pi), axis=(1, 2))
        if np.any(bad):
            raise ParameterError("start = reference is out of range where the regulator "
                                 "equations of the controller's model are singular (no "
                                 "steady state to start on): start must be given")
        for r in range(ns):
            X[f"x{r}"] = np.where(on_ref, f.pi[:, r, 1] * V_m, X[f"x{r}"])
    if layout.lines:
        f.mirror_initial(X)
    X.update({"z1": np.zeros(n), "z2": V_m.copy(), "cos": cos, "sin": sin})
    if "z_inv" in layout.x:
        X["z_inv"] = step_mod.inverse_amplitude(V_m)
    certified_W0 = _certified_W0(f, X, ns)
    certified_window = _certified_window(p, f, certified_W0)
    for q, sfx in enumerate(layout.all_suffixes):  # (u_prev set from sigma_0 below)
        X.update({f"h2{sfx}": h[:, q, 1], f"u_prev{sfx}": np.zeros(n)})
    X.update({f"u.{q}": np.zeros(n) for q in range(1, NQ)})
    if layout.output_current and not layout.lines:
        X[step_mod.VDOT] = np.zeros(n)
    for name in layout.metrics:
        met = metrics_mod.REGISTRY[name]
        X.update({r: np.full(n, v) for r, v in zip(met.rows, met.init, strict=True)})
    b.info.update(g=g, h=h, A0=f.A0)
    moved: dict[str, np.ndarray] = {}  # the core's rows a layer moved (droop's reference)
    for layer in layout.layers:
        K.update(layer.k_values(b))
        values = layer.x_values(b)
        moved.update({r: v for r, v in values.items() if r in X})
        X.update(values)
    del K["cos"], K["sin"]
    n_end = np.asarray(p.run.n_steps, np.int64)
    n_stop = np.full(n, INT64_MAX, np.int64)
    if b.stop is not None:
        n_stop = np.where(b.stop, 0, n_stop)
    M = np.ones(n, np.int64)
    for layer in layout.layers:
        period = layer.control_period(b)
        if period is not None:
            M = np.asarray(period, np.int64)
    Krows = np.stack([np.asarray(K[name], np.float64) for name in layout.k_rows])
    Xrows = np.stack([np.asarray(X[name], np.float64) for name in layout.x_rows])
    if step_mod.VDOT in layout.x:  # v_C' at sample 0 (a law may measure the output current)
        rows = Rows(Xrows)
        with np.errstate(invalid="ignore", over="ignore"):
            step_mod.make_vdot(layout, NUMPY_OPS)(Rows(Krows), rows, None)
        Xrows = np.stack(rows.rows)
    for q, sfx in enumerate(layout.all_suffixes):  # each law starts from its sigma_0
        sigma_of, _ = step_mod.make_decide(layout, NUMPY_OPS, sfx)
        with np.errstate(invalid="ignore"):
            sigma0 = sigma_of(Rows(Krows), Rows(Xrows), None)
        start = law_mod.x_values(h[:, q], sigma0, sfx)
        for layer in layout.layers:
            start.update(layer.start(b, q, sfx, sigma0))
        for name, value in start.items():
            Xrows[layout.x[name]] = moved.get(name, value)  # (h2 at the droop's omega)
    ok = model_status == Status.OK
    end = np.where(ok, np.minimum(n_end, n_stop), 0)
    k_win, k_prev = window_start(p, previous=True)
    E = np.stack([{"end": end, "k_win": k_win, "n_stop": n_stop, "k_prev": k_prev}[name]
                  for name in E_ROWS]).astype(np.int64)
    info = {"params": p, "theory_status": theory_status, "model_status": model_status,
            "margin": f.margin, "offset": f.offset, "sliding": f.sliding,
            "margin_sampled": f.margin_sampled,
            "error_sampled": f.error_sampled, "pi_iL": f.pi_iL, "n_inverters": counts,
            "certified": np.sqrt(f.cert_pinv11 * f.cert_gamma),
            "certified_window": certified_window, "certificates": f.certificates,
            "certified_W0": certified_W0}
    return Program(layout=layout, K=Krows, X=Xrows, E=E, n_end=n_end, M=M, info=info)


@dataclass
class _Fill:
    """What :func:`build` fills per group of systems: the plant's and the laws' rows in the
    layout's order, the theory's numbers, and the mirrors (an output of the state kept as
    a row of its own, ``y = c x``: its A_d row is c A_d, its B_d row c B_d, so it holds c x
    at every sample; a layout with lines keeps each inverter's capacitor voltage, output
    current and the load's voltage in rows of their own, and a system whose circuit has
    no such state mirrors them)."""

    Ad: np.ndarray
    Bd: np.ndarray
    g: np.ndarray
    h: np.ndarray
    pi_iL: np.ndarray
    pi: np.ndarray  # (systems, n, 2): the controller model's Pi (x(0) = Pi z(0) starts)
    margin: np.ndarray
    margin_sampled: np.ndarray
    error_sampled: np.ndarray
    theory_status: np.ndarray
    model_status: np.ndarray
    cos: np.ndarray
    sin: np.ndarray
    A0: np.ndarray  # the continuous A's first row (v_C'), in the layout's order
    offset: np.ndarray  # the error a controller model that is not the plant leaves
    sliding: np.ndarray  # whether the law's motion on its surface decays (bool)
    # the certified bound (hybrid_inverter.model.certificate; NaN where it does not apply):
    # W's ultimate level, its rate, (P^-1)_11 and the P of W = e^T P e (circuit rows)
    cert_gamma: np.ndarray = None
    cert_mu: np.ndarray = None
    cert_pinv11: np.ndarray = None
    cert_P: np.ndarray = None
    #: each group's certificate: (systems, A, B, the law's P and K, its Bound)
    certificates: list = field(default_factory=list)
    mirrors: list = field(default_factory=list)  # (systems, row, c (systems, n))
    #: a piecewise-linear load's modes after mode 0, per group: (systems, the layout rows
    #: of their circuit's states, the modes' (A, B (an input column per inverter), F, c,
    #: d), the load)
    pieces: list = field(default_factory=list)

    @classmethod
    def empty(cls, n: int, layout: Layout) -> _Fill:
        ns, NQ = layout.n, layout.inverters
        z = np.zeros
        return cls(z((n, ns, ns)), z((n, ns, NQ)), z((n, NQ, ns)), z((n, NQ, 2)), z((n, 2)),
                   z((n, ns, 2)), z(n), z(n), z(n), z(n, np.int8), z(n, np.int8), z(n), z(n),
                   z((n, ns)), z(n), np.ones(n, bool), *(np.full(n, np.nan) for _ in range(3)),
                   np.full((n, ns, ns), np.nan))

    def mirror(self, idx, row: int, c: np.ndarray) -> None:
        self.mirrors.append((idx, row, c))

    def apply_mirrors(self) -> None:
        """Set the mirrors' A_d and B_d rows (each c only reads states of the circuit)."""
        for idx, row, c in self.mirrors:
            self.Ad[idx, row, :] = np.einsum("sn,snm->sm", c, self.Ad[idx])
            self.Bd[idx, row, :] = np.einsum("sn,snq->sq", c, self.Bd[idx])

    def mirror_initial(self, X: dict[str, np.ndarray]) -> None:
        """The mirrors' initial values c x(0) (``X``: the state rows by name)."""
        ns = self.Ad.shape[-1]
        x0 = np.stack([np.asarray(X[f"x{r}"], np.float64) for r in range(ns)], axis=-1)
        for idx, row, c in self.mirrors:
            X[f"x{row}"] = np.array(X[f"x{row}"], np.float64)
            X[f"x{row}"][idx] = np.einsum("sn,sn->s", c, x0[idx])

    def mirror_node(self, layout: Layout, idx, N: int, i_out: np.ndarray) -> None:
        """Systems ``idx`` on one node (``N`` inverters, their output currents ``i_out``
        ``(S, N, ns)`` in the layout's order) in a layout with lines: every capacitor
        voltage and the load's voltage is the node's, x0; the line rows hold the output
        currents."""
        e0 = np.zeros((idx.size, layout.n))
        e0[:, 0] = 1.0
        for q in range(1, layout.inverters):
            self.mirror(idx, layout.voltage_row(q), e0)
        self.mirror(idx, layout.load_voltage_row, e0)
        for q in range(N):
            self.mirror(idx, layout.line_row(q), i_out[:, q])


def _certified(p, layout: Layout, n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per system: where the certified bound does not cover a layer of the law, the age in
    samples of the decision u acts on (1 without a layer: sigma_k decides u over
    [t_k, t_k+1)) and the hysteresis band (amperes) it may keep u within
    (:meth:`hybrid_inverter.core.layer.Layer.certified`)."""
    excluded, age, band = np.zeros(n, bool), np.ones(n), np.zeros(n)
    for layer in layout.layers:
        ex, more, b = layer.certified(p)
        if ex is not None:
            excluded |= np.broadcast_to(ex, (n,))
        age = age + np.broadcast_to(np.asarray(more, np.float64), (n,))
        band = band + np.broadcast_to(np.asarray(b, np.float64), (n,))
    return excluded, age, band


def _certified_window(p, f: _Fill, W0: np.ndarray) -> np.ndarray:
    """The certified bound on |v_C - v_C_ref| over the tracking window, from the run's
    initial W(0) = ``W0`` (:func:`_certified_W0`): the bound at the window's first sample,
    which holds at every later one (:func:`hybrid_inverter.model.certificate.bound_at`)."""
    t_win = window_start(p) / np.asarray(p.run.f_s, np.float64)
    return np.where(np.isnan(f.cert_gamma), np.nan,
                    certificate.bound_at(f.cert_gamma, f.cert_mu, f.cert_pinv11, W0, t_win))


def _certified_W0(f: _Fill, X: dict[str, np.ndarray], ns: int) -> np.ndarray:
    """W(0) = e(0)^T P e(0), e(0) = x(0) - Pi z(0), of the certified bound's P (NaN where
    there is none)."""
    x0 = np.stack([np.asarray(X[f"x{r}"], np.float64) for r in range(ns)], axis=-1)
    z0 = np.stack([X["z1"], X["z2"]], axis=-1)
    e0 = x0 - np.einsum("snk,sk->sn", np.nan_to_num(f.pi), z0)
    P = np.nan_to_num(f.cert_P)  # zero outside each system's circuit rows
    return np.where(np.isnan(f.cert_gamma), np.nan, np.einsum("sn,snm,sm->s", e0, P, e0))


def _build_one(p, load, idx, layout, f: _Fill, uncovered: np.ndarray, cert=None) -> None:
    """Fill the rows of systems ``idx`` (one half-bridge, load type ``load``)."""
    m = load.n
    omega = np.asarray(p.reference.omega)
    V_m = np.asarray(p.reference.V_m)
    values = circuit_values(p, idx, hat=False)
    A, B = plant_mod.circuit(load, values)
    if load.modes:
        f.pieces.append((idx, np.arange(m), [(Am, Bm[..., None], F, c, d) for Am, Bm, F, c, d
                                             in plant_mod.pieces(load, values)], load))
    (ad, bd), (c, s) = _discretize(A, B, np.asarray(p.run.f_s)[idx], omega[idx])
    f.Ad[idx, :m, :m], f.Bd[idx, :m, 0] = np.asarray(ad), np.asarray(bd)
    f.A0[idx, :m] = A[:, 0, :]
    f.cos[idx], f.sin[idx] = np.asarray(c), np.asarray(s)
    model, A_h, B_h, gg, hh = _design(p, load, idx)
    mh = load.model_load.n  # the model's states: the plant's first
    f.g[idx, 0, :mh], f.h[idx, 0] = gg, hh
    f.pi_iL[idx] = model.Pi[:, 1, :]
    f.pi[idx, :mh] = model.Pi
    f.model_status[idx] = model.status
    same, truth, f.margin[idx], f.offset[idx], f.sliding[idx] = _predict(
        A, B, model, A_h, B_h, gg, omega[idx], V_m[idx], load.covered)
    _, gamma_d, solvable = theory.regulator_sampled(np.asarray(ad), np.asarray(bd), c, s)
    f.margin_sampled[idx] = np.where(solvable & (truth.status == Status.OK),
                                     V_m[idx] * np.linalg.norm(gamma_d, axis=-1), np.nan)
    law = p.law
    tau = (np.asarray(law.delay, np.float64)[idx] + 1.0) / np.asarray(p.run.f_s)[idx]
    covered = ~uncovered[idx] & same & (model.status == Status.OK)
    # the estimate covers the delay (its tau), not a layer that says otherwise (dwell,
    # hysteresis, noise, droop, an estimated model) nor a model that is not the plant;
    # where the needed input exceeds the bridge's (V_m ||Gamma_d|| > 1) it is clipped near
    # its peaks, and the fundamental it loses adds
    f.error_sampled[idx] = np.nan if not load.covered else np.where(
        covered, theory.sampling_error(A, B, gg, truth.Gamma, omega[idx], V_m[idx], tau)
        + V_m[idx] * theory.clipping_loss(f.margin_sampled[idx]), np.nan)
    f.theory_status[idx] = truth.status
    if cert is not None and load.covered:
        _certify(p, idx, ~cert[0][idx] & same & (model.status == Status.OK), A, B[..., None],
                 model.P, gg[:, None, :], model.Gamma[:, None, :], np.arange(m), [1], cert, f)
    if layout.lines:  # its output current i_L - C v_C'
        i_out = -np.asarray(p.plant.C)[idx, None, None] * f.A0[idx][:, None, :]
        i_out[:, 0, 1] += 1.0
        f.mirror_node(layout, idx, 1, i_out)


def _certify(p, idx, ok, A, B, P, K, Gamma, pos, current, cert, f: _Fill) -> None:
    """The certified bound of systems ``idx`` where ``ok`` (the model the plant, a load
    Theorem 1 covers, every layer covered): W = e^T P e with the law's P (S, n, n) and
    gains K (S, N, n), the plant (A, B (S, n, N)) and Gamma (S, N, 2) in the circuit's
    order; ``pos``: the layout's row of each circuit state, ``current``: each inverter's
    i_L among them (where its hysteresis band is measured)."""
    at = idx[ok]
    if not at.size:
        return
    _, age, band = cert
    V_m = np.asarray(p.reference.V_m, np.float64)[at]
    u_bar = V_m[:, None] * np.linalg.norm(Gamma[ok], axis=-1)
    T = age[at] / np.asarray(p.run.f_s, np.float64)[at]
    K = K[ok]
    bands = np.stack([law_mod.band(band[at], K[:, q, r]) for q, r in enumerate(current)], -1)
    b = certificate.sampled_bound(A[ok], B[ok], P[ok], u_bar, T, bands, K=K)
    f.cert_gamma[at], f.cert_mu[at], f.cert_pinv11[at] = b.gamma, b.mu, b.pinv11
    f.cert_P[at[:, None, None], pos[None, :, None], pos[None, None, :]] = P[ok]
    f.certificates.append((at, A[ok], B[ok], P[ok], K, b))


def _mode_rows(p: Params, layout: Layout, pieces: list) -> dict[str, np.ndarray]:
    """The rows of the modes after mode 0 (:attr:`Layout.modes`): each mode's exact ZOH of
    its affine circuit x' = A x + B u + F (A_d, each inverter's B_d and F_d, the ZOH of F
    held), its guard, and with output currents its v_C' row and affine term.  A system
    whose load has fewer modes never enters the others (guard c = 0 > d = inf); ``pieces``:
    ``(idx, pos, modes, load)`` of each group of systems (:attr:`_Fill.pieces`)."""
    n, ns, M = int(np.size(p.run.f_s)), layout.n, layout.modes
    out = {}
    for m in range(1, M):
        out.update({f"Ad{r}_{c}@{m}": np.zeros(n) for r in range(ns) for c in range(ns)})
        out.update({f"{a}{r}@{m}": np.zeros(n) for a in ("Bd", "Fd") for r in range(ns)})
        out.update({f"Bd{r}{sfx}@{m}": np.zeros(n) for sfx in layout.suffixes
                    for r in range(ns)})
        out.update({f"G{m}_{c}": np.zeros(n) for c in range(ns)})
        out[f"Gd{m}"] = np.full(n, np.inf)
        if layout.output_current and not layout.lines:
            out.update({f"dv{r}@{m}": np.zeros(n) for r in range(ns)})
            out[f"dvf@{m}"] = np.zeros(n)
    dt = 1.0 / np.asarray(p.run.f_s, np.float64)
    for idx, pos, modes, load in pieces:
        for m, (A, B, F, c, d) in enumerate(modes, start=1):
            ad, bd0 = discretize.zoh(A, B[..., 0], dt[idx])
            _, fd = discretize.zoh(A, F, dt[idx])
            for r in (load.resets[m - 1] if load.resets else ()):  # x_r := 0, then the step
                ad[..., :, r] = 0.0
            for q, sfx in enumerate(layout.all_suffixes[:B.shape[-1]]):
                bd = bd0 if q == 0 else discretize.zoh(A, B[..., q], dt[idx])[1]
                for r, at in enumerate(pos):
                    out[f"Bd{at}{sfx}@{m}"][idx] = bd[:, r]
            for r, at in enumerate(pos):
                out[f"Fd{at}@{m}"][idx] = fd[:, r]
                out[f"G{m}_{at}"][idx] = c[:, r]
                for col, at_c in enumerate(pos):
                    out[f"Ad{at}_{at_c}@{m}"][idx] = ad[:, r, col]
                if f"dv{at}@{m}" in out:
                    out[f"dv{at}@{m}"][idx] = A[:, 0, r]
            out[f"Gd{m}"][idx] = d
            if f"dvf@{m}" in out:
                out[f"dvf@{m}"][idx] = F[:, 0]
    for m, r, c in layout.mode_zeros:  # the terms the step leaves out must be zero
        names = [f"G{m}_{c}"] if r < 0 else [f"Ad{r}_{c}@{m}"] + ([f"dv{c}@{m}"] if r == 0
                                                                  else [])
        for name in names:
            if name in out and np.any(out[name] != 0):
                raise AssertionError(f"{name} is not zero where the layout leaves it out")
    return {name: value for name, value in out.items() if name in layout.k}


def output_current(prog: Program, x: list[np.ndarray]) -> np.ndarray:
    """The output current i_L - C v_C' (what the inverter feeds its load) at recorded
    samples: ``x`` the plant's state rows, each ``(m, n)`` over m samples; v_C' from each
    load's circuit in the mode its guards pick (exact at the samples).  NaN with parallel
    inverters (each has its own: the parallel layer's results)."""
    lay = prog.layout
    out = np.full(np.shape(x[0]), np.nan)
    if lay.parallel:
        return out
    p = prog.info["params"]
    C = np.asarray(p.plant.C, np.float64)
    for load, idx in plant_mod.groups(p.plant.load):
        values = circuit_values(p, idx, hat=False)
        A, _ = plant_mod.circuit(load, values)
        X = np.stack([x[r][:, idx] for r in range(load.n)], axis=-1)  # (m, S, n)
        vdot = np.einsum("sn,msn->ms", A[:, 0, :], X)
        modes = plant_mod.pieces(load, values)
        mode = plant_mod.mode_of(modes, X)
        for m, (Am, _, Fm, _, _) in enumerate(modes, start=1):
            vdot = np.where(mode == m, np.einsum("sn,msn->ms", Am[:, 0, :], X) + Fm[:, 0],
                            vdot)
        out[:, idx] = X[..., 1] - C[idx] * vdot
    return out


def _native_positions(layout: Layout, rows: dict[str, list[int]], N: int, lines: bool,
                      n: int) -> np.ndarray:
    """The layout's row of each state of a parallel circuit (native order, ``n`` states)."""
    pos = np.full(n, -1)
    pos[0] = 0
    for q in range(N):
        pos[rows["iL"][q]] = layout.current_row(q)
    for i, r in enumerate(rows["load"]):
        pos[r] = 2 + i
    if lines:
        for q in range(1, N):
            pos[rows["v"][q]] = layout.voltage_row(q)
        for q in range(N):
            pos[rows["line"][q]] = layout.line_row(q)
        for r in rows["vo"]:
            pos[r] = layout.load_voltage_row
    assert np.all(pos >= 0)
    return pos


def _build_parallel(p, load, N: int, lines: bool, idx, layout: Layout, f: _Fill,
                    cert=None) -> None:
    """Fill the rows of systems ``idx`` (``N`` half-bridges, load type ``load``, with lines
    or on one node): the circuit's states go to the layout's rows."""

    sub = map_leaves(lambda v: np.asarray(v)[idx], p)
    d = circuits.design(sub, load, N, lines)
    circ = d.circuit
    dt = 1.0 / np.asarray(sub.run.f_s)
    pos = _native_positions(layout, circ.rows, N, lines, circ.A.shape[-1])
    ii = idx[:, None, None]
    for q in range(N):
        ad, bd = discretize.zoh(circ.A, circ.B[..., q], dt)
        f.Bd[idx[:, None], pos[None, :], q] = bd
    f.Ad[ii, pos[None, :, None], pos[None, None, :]] = ad
    f.A0[idx[:, None], pos[None, :]] = circ.A[:, 0, :]
    f.g[ii, np.arange(N)[None, :, None], pos[None, None, :]] = d.g
    f.h[idx, :N] = d.h
    c, s = discretize.rotation(np.asarray(sub.reference.omega), dt)
    f.cos[idx], f.sin[idx] = c, s
    f.pi_iL[idx] = d.pi_iL
    f.pi[ii, pos[None, :, None], np.arange(2)[None, None, :]] = d.Pi
    if d.pieces:
        f.pieces.append((idx, pos, d.pieces, load))
    f.model_status[idx] = d.model_status
    f.margin[idx] = d.margin
    f.theory_status[idx] = d.theory_status
    f.margin_sampled[idx] = f.error_sampled[idx] = np.nan
    if cert is not None and load.covered and not lines:  # the centralised law on one node
        ok = ((np.asarray(sub.parallel.coordination) == 1) & model_is_plant(sub)
              & (d.model_status == Status.OK) & ~cert[0][idx])
        _certify(p, idx, ok, circ.A, circ.B, d.P, d.g, d.Gamma, pos, circ.rows["iL"], cert,
                 f)  # (d.g: the centralised law's gains B^T P, the law's own)
    # (no prediction of a mismatch's offset here)
    f.offset[idx] = np.where(model_is_plant(sub), 0.0, np.nan)
    if layout.lines:
        def in_layout(c):  # a row of the native state, in the layout's order
            out = np.zeros(c.shape[:-1] + (layout.n,))
            out[..., pos] = c
            return out

        if not lines:
            f.mirror_node(layout, idx, N, in_layout(circ.i_out))
        elif not circ.rows["vo"]:  # the R and RL loads' voltage is an output, not a state
            f.mirror(idx, layout.load_voltage_row, in_layout(circ.v_load))


def _refuse_with_parallel(p: Params, several: np.ndarray) -> None:
    """One-line errors for what parallel inverters (``several``: n_inverters >= 2 or a
    line impedance) do not run with: a model of an inverter's filter other than its own."""
    for hat in ("L_hat", "C_hat", "r_L_hat"):
        plant = hat[:-4]
        if np.any(several & (np.asarray(getattr(p.controller, hat))
                             != np.asarray(getattr(p.plant, plant)))):
            raise ParameterError(f"{hat} is out of range with n_inverters >= 2 or a line: each "
                                 f"inverter's model of its own filter is its {plant} "
                                 f"({hat} must equal {plant})")


def _predict(A, B, model, A_h, B_h, g, omega, V_m, covered=True):
    """The prediction for plants (A, B) under controllers designed on (A_h, B_h) (``model``,
    their gains ``g``): ``(same, truth, margin, offset, sliding)``: whether the model is
    the plant, the plant's theory, Theorem 1's margin (with a model that is not the plant
    :func:`hybrid_inverter.model.theory.mismatch`'s, NaN where the plant has no theorem), the
    offset it leaves (NaN where the motion on the surface does not decay: no steady state)
    and whether that motion decays.  A load Theorem 1 does not ``cover`` (piecewise linear:
    A, B its mode 0's; or with sources) has no theorem: status nonlinear, no margin, no
    offset."""
    if not covered:
        nan = np.full(np.shape(omega), np.nan)
        status = np.full(np.shape(omega), Status.NONLINEAR, np.int8)
        truth = theory.Solution(Pi=None, Gamma=None, P=None, status=status)
        return np.zeros(status.shape, bool), truth, nan, nan, np.zeros(status.shape, bool)
    same = np.all(A_h == A, axis=(-2, -1)) & np.all(B_h == B, axis=-1)
    truth = model if same.all() else theory.solve(A, B, omega)
    margin, offset, sliding = truth.margin(V_m), np.zeros(same.shape), np.ones(same.shape, bool)
    if not same.all():  # the model's gains and reference state on the plant
        m, off, slides = theory.mismatch(A, B, g, model.Pi, omega, V_m)
        applies = truth.status == Status.OK
        margin = np.where(same, margin, np.where(applies, m, np.nan))
        offset = np.where(same, 0.0, np.where(applies & slides, off, np.nan))
        sliding = same | (applies & slides)
    return same, truth, margin, offset, sliding


def _design(p: Params, load, idx):
    """The controller of systems ``idx`` (of one load type) from its model's values: the
    theory's solution, the model's A and B, and the law's g and h."""
    A_h, B_h = plant_mod.circuit(load.model_load, circuit_values(p, idx, hat=True))
    model = theory.solve(A_h, B_h, np.asarray(p.reference.omega)[idx],
                         np.asarray(p.controller.alpha)[idx])
    gg, hh = model.gains(B_h)
    return model, A_h, B_h, gg, hh


def redesign(prog: Program, params: Params, cols, k: int) -> Program:
    """``prog`` with the controller of columns ``cols`` designed anew for the model of flat
    ``params`` (the plant, the reference and the state unchanged): the law's rows (g, h1,
    the hysteresis band, h2), the model's i_L row of Pi and its status.  What the online
    estimator does at an update at sample ``k``, without rebuilding the plant's rows (a
    system whose new model has no controller stops at ``k``, its status says why)."""
    lay = prog.layout
    cols = np.asarray(cols)
    K, X = np.array(prog.K), np.array(prog.X)
    pi_iL = np.array(prog.info["pi_iL"])
    status = np.array(prog.info["model_status"])
    pred = {name: np.array(prog.info[name]) for name in ("margin", "offset", "sliding")}
    p = params.flat()
    sub = map_leaves(lambda v: np.asarray(v)[cols], p)
    for load, idx in plant_mod.groups(sub.plant.load):
        model, A_h, B_h, gg, hh = _design(sub, load, idx)
        at = cols[idx]
        A, B = plant_mod.circuit(load, circuit_values(sub, idx, hat=False))
        (_, _, pred["margin"][at], pred["offset"][at], pred["sliding"][at]) = _predict(
            A, B, model, A_h, B_h, gg, np.asarray(sub.reference.omega)[idx],
            np.asarray(sub.reference.V_m)[idx], load.covered)
        g = np.zeros((idx.size, lay.n))
        g[:, :load.model_load.n] = gg
        rows = law_mod.k_values(g, hh)
        part = Build(p=map_leaves(lambda v, idx=idx: np.asarray(v)[idx], sub), n=idx.size,
                     layout=lay, K={}, X={}, info={"g": g[:, None, :], "h": hh[:, None, :]})
        for layer in lay.layers:  # the rows that follow the law's gains (a band)
            rows.update(layer.law_k_values(part))
        for name, value in rows.items():
            K[lay.k[name], at] = value
        X[lay.x["h2"], at] = hh[:, 1]
        pi_iL[at] = model.Pi[:, 1, :]
        status[at] = np.where(status[at] != Status.OK, status[at], model.status)
    info = dict(prog.info, params=p, pi_iL=pi_iL, model_status=status, **pred)
    E = np.array(prog.E)
    E[END] = np.where(status != Status.OK, np.minimum(E[END], k), E[END])
    return prog.replace(K=K, X=X, E=E, info=info)


def refuse_uncontrolled(prog: Program) -> None:
    """Raise a one-line ParameterError, before any work, where no system of ``prog`` has a
    controller (its model not Hurwitz, or its regulator equations singular): a run of
    nothing but statuses.  (A sweep's points that have none are data: their status.)"""
    status = np.asarray(prog.info["model_status"])
    if status.size == 0 or np.any(status == Status.OK):
        return
    p = prog.info["params"]
    why = Status(int(status[0]))
    several = circuits.counts(p) > 1
    loop = np.array([plant_mod.LOADS[int(c)].dc_loop for c in np.asarray(p.plant.load)])
    if (why == Status.NOT_HURWITZ and np.all(np.asarray(p.plant.r_L) == 0)
            and np.all(several | loop)):
        name = plant_mod.LOADS[int(np.asarray(p.plant.load)[0])].name
        what, which = (("the centralised law of two or more inverters (the bridges' "
                        "inductors form a loop with no resistance)", "r_L and each r_L.q")
                       if np.any(several) else
                       (f"the {name} load (a DC current circulates through the bridge, L and "
                        "L_o)", "r_L"))
        raise ParameterError(f"r_L = 0 is out of range for {what}: the controller's model "
                             f"is not Hurwitz, no P exists; {which} must be > 0")
    raise ParameterError(f"no controller can be built for this run ({why.label}): "
                         f"{why.message}")


def window_start(p: Params, previous: bool = False):
    """The tracking window's first sample N - n_T + 1 (n_T = round(2 pi f_s / omega)); with
    ``previous`` also the first sample of the period before it, N - 2 n_T + 1 (both >= 0)."""
    p = p.flat()
    n_end = np.asarray(p.run.n_steps, np.int64)
    n_period = period_samples(p.run.f_s, p.reference.omega)
    k_win = np.maximum(0, n_end - n_period + 1)
    if previous:
        return k_win, np.maximum(0, n_end - 2 * n_period + 1)
    return k_win


def window_rows(layout: Layout, segment: bool = True) -> dict[str, float]:
    """The state rows the windows' metrics keep (the tracking window's and the period's
    before it; the layers' too) and their initial values: what starts afresh with each
    segment's windows (``segment``: the segment's metrics' rows too; False at a horizon,
    which is no new segment)."""
    kinds = (True, "previous", "segment") if segment else (True, "previous")
    rows = {r: v for name in layout.metrics if metrics_mod.REGISTRY[name].window in kinds
            for r, v in zip(metrics_mod.REGISTRY[name].rows, metrics_mod.REGISTRY[name].init,
                            strict=True)}
    for layer in layout.layers:
        rows.update(layer.window_rows(layout))
    return rows


#: Results that say what did not run: kept as they are where a system did not run.
_STATUS_RESULTS = ("status", "theory_status", "predicted_margin", "predicted_stable",
                   "predicted_offset", "predicted_margin_sampled", "estimated_error_sampled",
                   "certified_error_sampled", "certified_error_window",
                   "estimated_verdict", "verdict")


def finish(prog: Program) -> dict[str, np.ndarray]:
    """Every metric of the registry (and the layers' outputs) from the rows after sample N.

    The last sample N joins the loop metrics through their own updates; a run that
    overflowed has status non-finite (decided from the final state, which stays non-finite
    once it is: never from a running max), one a layer stopped its own status; both a
    non-finite run and a point without a controller have NaN metrics and switchings -1.
    """
    lay = prog.layout
    X = Rows(np.array(prog.X))
    x = lay.x
    n = prog.n
    up = X[x["u_prev"], None]
    v, i, z1, z2 = (X[x[r], None] for r in (f"x{lay.load_voltage_row}", "x1", "z1", "z2"))
    live = np.ones(n, bool)
    with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
        io = i
        if lay.output_current:  # the window's metrics see the output current
            K = Rows(prog.K)
            if not lay.lines:
                step_mod.make_vdot(lay, NUMPY_OPS)(K, X, None)
            io = step_mod.make_output_current(lay, NUMPY_OPS)(K, X, None, 0)
        for name in lay.metrics:
            met = metrics_mod.REGISTRY[name]
            if met.window == "previous":  # sample N is in the tracking window only
                continue
            if name in lay.owned_metrics:  # a layer's (each parallel inverter's)
                continue
            met.update(met.row_map(x), NUMPY_OPS)(
                X, None, live, v, io if met.window is True else i, z1, z2, up, up)
        for layer in lay.layers:
            layer.join_last(lay, Rows(prog.K), X, live)
    rows = {name: X[x[name], None] for name in lay.x_rows}
    p = prog.info["params"]
    k_win = prog.E[K_WIN]
    state = [rows[f"x{r}"] for r in range(lay.n)]
    if "peak_i_L" in rows:
        state.append(rows["peak_i_L"])
    finite = np.all(np.isfinite(state), axis=0)
    status = np.where(finite, Status.OK, Status.NONFINITE).astype(np.int8)
    ctx: dict[str, Any] = {"n_win": (prog.n_end - k_win + 1).astype(np.float64),
                           "n_period": period_samples(p.run.f_s, p.reference.omega),
                           "n_exact": period_exact(p.run.f_s, p.reference.omega),
                           "n_prev": (k_win - prog.E[K_PREV]).astype(np.float64),
                           "V_m": np.asarray(p.reference.V_m),
                           "t_end": np.asarray(p.run.t_end), "f_s": np.asarray(p.run.f_s),
                           "v_C": rows["x0"], "i_L": rows["x1"],
                           "margin": prog.info["margin"],
                           "margin_sampled": prog.info["margin_sampled"],
                           "error_sampled": prog.info["error_sampled"],
                           "certified": prog.info["certified"],
                           "certified_window": prog.info["certified_window"],
                           "theory_status": prog.info["theory_status"],
                           "offset": prog.info["offset"], "sliding": prog.info["sliding"]}
    f = Finish(p=p, layout=lay, prog=prog, rows=rows, status=status, ctx=ctx)
    for layer in lay.layers:  # a layer's status and operating point
        layer.finish_state(f)
    model_status = prog.info["model_status"]
    status = np.where(model_status != Status.OK, model_status, f.status).astype(np.int8)
    ctx["status"] = status
    out: dict[str, np.ndarray] = {}
    with np.errstate(invalid="ignore", divide="ignore"):
        for name, met in metrics_mod.REGISTRY.items():
            if met.update is not None and name not in lay.metrics:
                continue
            if any(need not in lay.metrics for need in met.needs):
                continue
            out[name] = ctx[name] = np.asarray(met.result(rows, ctx))
        for layer in lay.layers:
            layer.finish(f, out)
    # a point that never ran, or whose state overflowed (its running maxima may have
    # skipped NaN: GPU max ignores it), has no metric values, only its status
    unrun = (model_status != Status.OK) | (status == Status.NONFINITE)
    for name, value in out.items():
        if name in _STATUS_RESULTS:  # they say what did not run
            continue
        if value.dtype.kind == "f":
            out[name] = np.where(unrun, np.nan, value)
        elif value.dtype.kind == "i":
            out[name] = np.where(unrun, -1, value)
    out.update(f.extra)
    for layer in lay.layers:
        layer.finalize(f, out)
    return out

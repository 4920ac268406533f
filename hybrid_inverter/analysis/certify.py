"""Lyapunov certificates with cvxpy: an independent check of P, and where the paper stops.

* :func:`certify_P` poses A^T P + P A = -alpha I, P = P^T >= eps I as an SDP and compares
  the solver's P with the closed form.  The problem is built once with ``cp.Parameter``
  (DPP) and re-solved for every grid point of a map (:class:`LyapunovSDP`).
* :func:`fixed_controller_range` gives the plant loads R for which a controller built for
  R_hat keeps A(R)^T P + P A(R) negative definite, with P = P(R_hat).  Since A is affine in
  g = 1/R, A(R)^T P + P A(R) = -alpha I + (g - g_hat) M1, so the range follows from the two
  eigenvalues of M1 in closed form; it is also checked by an SDP on both sides.
* :func:`robust_common_P` looks for one P with A(R)^T P + P A(R) < 0 on a whole interval
  [R_1, R_2] (and boxes in L and C): the condition is affine in (1/R, 1/L, 1/C) except for
  the product 1/(R C), which is treated as its own coordinate, so the LMIs at the vertices
  of the box (an over-approximation of the parameter set) imply them everywhere inside.
  :func:`largest_robust_range` bisects for the widest interval around a nominal R.

Every certificate works for any load type of :mod:`hybrid_inverter.model.plant` (pass the one
system's ``params``): P is then compared with the Lyapunov solution of the model's A
(:mod:`hybrid_inverter.model.theory`), the fixed-controller range is found by bisection on the
largest eigenvalue (the certified set of R is an interval, since A is affine in R or in
1/R for every load type), and a common P is sought over an interval of R with the other
values fixed (the two ends are the vertices).  The paper's circuit (the R load, r_L = 0)
keeps its closed forms.  Where the model's A is not Hurwitz there is no P: the result says
so (not certified), it never raises.

Every result says whether it is certified; an infeasible or inaccurate solve is reported
as not certified, never raised.  Solver: Clarabel (an interior-point conic solver installed
with the package), SCS as a fallback.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np

from ..model import certificate, circuits, plant, theory
from ..model.circuits import circuit_values
from ..model.params import HAT_OF, Params
from ..model.plant import LOAD_NAMES
from ..util.status import Status

__all__ = [
    "CertifyError",
    "CertificateResult",
    "LyapunovSDP",
    "certify_centralised",
    "certify_P",
    "fixed_controller_range",
    "robust_common_P",
    "largest_robust_range",
    "report",
    "empirical_range",
    "SampledP",
    "sampled_P",
    "DEFAULT_SOLVER",
]

DEFAULT_SOLVER = "CLARABEL"
#: Relative residual of the Lyapunov equation accepted as a certificate.
RESIDUAL_TOL = 1e-7


class CertifyError(RuntimeError):
    """cvxpy or a solver is missing (one-line message)."""


def _cvxpy():
    try:
        import cvxpy as cp
    except ImportError:  # pragma: no cover - cvxpy is a dependency
        raise CertifyError("certification needs cvxpy (pip install cvxpy clarabel)") from None
    return cp


def _check_solver(cp, solver: str) -> str:
    solver = solver.upper()
    if solver not in cp.installed_solvers():
        raise CertifyError(f"solver {solver!r} is not installed: installed are "
                           f"{', '.join(cp.installed_solvers())}")
    return solver


def _A(R, L, C):
    return np.array([[-1.0 / (R * C), 1.0 / C], [-1.0 / L, 0.0]])


def _P_closed(R, L, C, alpha):
    from ..model import closed_form as model

    return np.asarray(model.P_closed_form(R, L, C, alpha))


def _one(params) -> dict[str, float]:
    """The values of a one-system Params record, by name."""
    if int(np.prod(params.shape)) != 1:
        raise ValueError("a certificate is for one system: give scalar parameters")
    return {k: float(np.asarray(v).reshape(-1)[0]) for k, v in params.as_dict().items()}


def paper_circuit(params) -> bool:
    """The paper's circuit: the R load without r_L, in the plant and in the model."""
    d = _one(params)
    return d["load"] == 0 and d["r_L"] == 0 and d["r_L_hat"] == 0


def plant_A(params, *, model: bool = False):
    """``R -> A(R)`` of the plant (or with ``model`` the controller's model: a load Theorem 1
    does not cover is modelled by its linear model's type, R for the bridge) of one
    system, its other values fixed."""

    d = _one(params)
    load = plant.LOADS[int(d["load"])]
    if model:
        load = load.model_load
    vals = {k: float(v[0]) for k, v in
            circuit_values(params.flat(), slice(None), hat=model).items()}

    def A_of(R):
        return plant.circuit(load, {**vals, "R": float(R)})[0]

    return A_of


def model_P(params, R_hat: float | None = None) -> np.ndarray | None:
    """P of the controller's model (A_hat^T P + P A_hat = -alpha I), None if not Hurwitz."""

    d = _one(params)
    A = plant_A(params, model=True)(d["R_hat"] if R_hat is None else R_hat)
    if not theory.hurwitz(A):
        return None
    return theory.lyapunov(A, d["alpha"])


@dataclass
class CertificateResult:
    """One certificate of P for (R, L, C, alpha)."""

    certified: bool
    status: str
    solver: str
    P_closed_form: list | None  # the reference P: closed form (R load) or Lyapunov solve
    P_certified: list | None
    relative_difference: float | None
    residual: float | None  # ||A^T P + P A + alpha I||_F / alpha for the solver's P
    eig_lyapunov: list | None  # eigenvalues of A^T P + P A (solver's P)
    eig_P: list | None
    tolerances: dict = field(default_factory=dict)
    parameters: dict = field(default_factory=dict)
    message: str = ""

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


class LyapunovSDP:
    """The SDP  find P = P^T  s.t.  A^T P + P A = -alpha I,  P >= eps I  (minimize trace P).

    Built once with A and alpha as parameters (DPP), then re-solved per grid point.
    The equality has a unique solution when A is Hurwitz, so the objective only selects a
    well-scaled solver path; P >= eps I certifies positive definiteness with a margin.
    """

    def __init__(self, solver: str = DEFAULT_SOLVER, eps_rel: float = 1e-9):
        cp = _cvxpy()
        self.cp = cp
        self.solver = _check_solver(cp, solver)
        self.eps_rel = eps_rel
        self._problems: dict[int, tuple] = {}
        # the paper's 2-state problem up front; ``problem`` is the one solved last
        self.A, self.alpha, self.eps, self.P, self.problem = self._problem(2)

    def _problem(self, n: int):
        """The DPP problem for n states (built once per n)."""
        if n not in self._problems:
            cp = self.cp
            A = cp.Parameter((n, n), name="A")
            alpha = cp.Parameter(nonneg=True, name="alpha")
            eps = cp.Parameter(nonneg=True, name="eps")
            P = cp.Variable((n, n), symmetric=True, name="P")
            problem = cp.Problem(cp.Minimize(cp.trace(P)),
                                 [A.T @ P + P @ A == -alpha * np.eye(n), P >> eps * np.eye(n)])
            assert problem.is_dpp()
            self._problems[n] = (A, alpha, eps, P, problem)
        return self._problems[n]

    def solve(self, R, L, C, alpha=1.0) -> CertificateResult:
        """Certify P for the plant matrix A(R, L, C) against the closed form."""
        params = {"R": float(R), "L": float(L), "C": float(C), "alpha": float(alpha)}
        return self.solve_matrix(_A(R, L, C), alpha, _P_closed(R, L, C, alpha), params)

    def solve_params(self, params) -> CertificateResult:
        """Certify P of the controller's model of one system (any load type; parallel
        inverters: the centralised law's P of the whole circuit)."""

        d = _one(params)
        if circuits.is_parallel(params.flat()):
            A, P0, shown = circuits.centralised_model(params.flat())
            return self.solve_matrix(A, d["alpha"], P0, shown)
        if paper_circuit(params):
            return self.solve(d["R_hat"], d["L_hat"], d["C_hat"], d["alpha"])

        A = plant_A(params, model=True)(d["R_hat"])
        shown = {"load": LOAD_NAMES[int(d["load"])], **{k: d[k] for k in (*HAT_OF, "alpha")}}
        return self.solve_matrix(A, d["alpha"], model_P(params), shown)

    def solve_matrix(self, A, alpha=1.0, P0=None, params=None) -> CertificateResult:
        """Certify a P > 0 with A^T P + P A = -alpha I for any n x n ``A`` (P0: a reference).

        Where A is not Hurwitz no such P exists: not certified (P0 None), never raised.
        """

        cp = self.cp
        A = np.asarray(A, dtype=np.float64)
        n = A.shape[0]
        params = params or {"A": A.tolist(), "alpha": float(alpha)}
        tol = {"residual_tol": RESIDUAL_TOL, "eps_rel": self.eps_rel}
        if P0 is None:
            if not theory.hurwitz(A):
                return CertificateResult(False, "not_hurwitz", self.solver, None, None, None,
                                         None, None, None, tol, params,
                                         "A is not Hurwitz: no P > 0 solves A^T P + P A = "
                                         "-alpha I")
            P0 = theory.lyapunov(A, alpha)
        self.A, self.alpha, self.eps, self.P, self.problem = self._problem(n)
        # scale: P entries are about alpha / ||A||, so ask P >= eps_rel * that
        scale = alpha / np.linalg.norm(A, 2)
        self.A.value, self.alpha.value, self.eps.value = A, float(alpha), self.eps_rel * scale
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", UserWarning)  # reported through the status
                self.problem.solve(solver=self.solver)
        except cp.error.SolverError as exc:
            return CertificateResult(False, "solver_error", self.solver, P0.tolist(), None,
                                     None, None, None, None, tol, params, str(exc).split("\n")[0])
        status = self.problem.status
        P = self.P.value
        if P is None or status not in ("optimal", "optimal_inaccurate"):
            return CertificateResult(False, status, self.solver, P0.tolist(), None, None, None,
                                     None, None, tol, params, f"solver status {status}")
        P = 0.5 * (P + P.T)
        M = A.T @ P + P @ A
        residual = float(np.linalg.norm(M + alpha * np.eye(n)) / alpha)
        eig_M = np.linalg.eigvalsh(M)
        eig_P = np.linalg.eigvalsh(P)
        rel = float(np.linalg.norm(P - P0) / np.linalg.norm(P0))
        ok = (status == "optimal" and residual <= RESIDUAL_TOL and eig_P[0] > 0
              and eig_M[-1] < 0)
        msg = "certified" if ok else (
            f"not certified: status {status}, residual {residual:.2e}, "
            f"min eig P {eig_P[0]:.3e}, max eig A^T P + P A {eig_M[-1]:.3e}")
        return CertificateResult(bool(ok), status, self.solver, P0.tolist(), P.tolist(), rel,
                                 residual, eig_M.tolist(), eig_P.tolist(), tol, params, msg)


def certify_P(R=50.0, L=450e-6, C=2.5e-3, alpha=1.0, *, solver: str = DEFAULT_SOLVER,
              params=None) -> CertificateResult:
    """Certify the closed-form P(R, L, C, alpha) with an SDP (see :class:`LyapunovSDP`).

    With ``params`` (one system, any load type): P of its controller's model instead.
    """
    if params is not None:
        return LyapunovSDP(solver).solve_params(params)
    return LyapunovSDP(solver).solve(R, L, C, alpha)


# -- a fixed controller on a changed plant ------------------------------------------------

@dataclass
class RangeResult:
    """An interval of plant R certified for a fixed P, closed form and SDP-checked."""

    R_hat: float
    R_min: float
    R_max: float  # math.inf when unbounded
    checked: bool  # SDP/eigenvalue checks just inside (certified) and outside (not)
    details: dict = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["R_max"] = None if math.isinf(self.R_max) else self.R_max
        return d


def lyapunov_max_eig(P, R, L=None, C=None, *, A_of=None) -> float:
    """Largest eigenvalue of A(R)^T P + P A(R) (negative: P certifies A(R)).

    A(R) is the R load's (with L, C) or ``A_of(R)`` (any load type, :func:`plant_A`).
    """
    A = A_of(R) if A_of is not None else _A(R, L, C)
    return float(np.linalg.eigvalsh(A.T @ P + P @ A)[-1])


def fixed_controller_range(R_hat=50.0, L=450e-6, C=2.5e-3, alpha=1.0, *,
                           L_hat=None, C_hat=None, rel_check=1e-6,
                           params=None) -> RangeResult:
    """Plant loads R for which P = P(R_hat, L_hat, C_hat) keeps A(R)^T P + P A(R) < 0.

    With L_hat = L and C_hat = C: A(R) = A(R_hat) + (g - g_hat) A1, g = 1/R,
    A1 = [[-1/C, 0], [0, 0]], so A^T P + P A = -alpha I + (g - g_hat) M1 with
    M1 = A1^T P + P A1; M1 has one negative and one positive eigenvalue, giving
    g in (g_hat + alpha / lambda_min, g_hat + alpha / lambda_max).  The ends are checked
    numerically: certified at (1 -/+ rel_check) inside, not certified outside.

    With ``params`` (one system, any load type; R_hat from the argument): P of its model,
    the plant's A(R) with its other values, and the range by bisection.
    """
    if params is not None and not paper_circuit(params):
        P = model_P(params, R_hat=R_hat)
        if P is None:
            return RangeResult(float(R_hat), math.nan, math.nan, False,
                               {"method": "bisection", "message": "the model's A is not "
                                "Hurwitz: there is no P"})
        return _range_by_bisection(P, R_hat, None, None, 1.0 / R_hat, rel_check,
                                   A_of=plant_A(params))
    if params is not None:
        d = _one(params)
        L, C, alpha, L_hat, C_hat = d["L"], d["C"], d["alpha"], d["L_hat"], d["C_hat"]
    L_hat = L if L_hat is None else L_hat
    C_hat = C if C_hat is None else C_hat
    P = _P_closed(R_hat, L_hat, C_hat, alpha)
    A_hat = _A(R_hat, L, C)
    M_hat = A_hat.T @ P + P @ A_hat  # = -alpha I when the model's L, C are the plant's
    A1 = np.array([[-1.0 / C, 0.0], [0.0, 0.0]])
    M1 = A1.T @ P + P @ A1
    g_hat = 1.0 / R_hat
    if not np.allclose(M_hat, -alpha * np.eye(2), rtol=1e-9, atol=1e-12 * alpha):
        # L_hat or C_hat differ from the plant: solve max eig(M_hat + d M1) = 0 numerically
        return _range_by_bisection(P, R_hat, L, C, g_hat, rel_check)
    lam = np.linalg.eigvalsh(M1)
    g_lo = g_hat + alpha / lam[0] if lam[0] < 0 else -math.inf
    g_hi = g_hat + alpha / lam[-1] if lam[-1] > 0 else math.inf
    R_min = 1.0 / g_hi if math.isfinite(g_hi) else 0.0
    R_max = 1.0 / g_lo if g_lo > 0 else math.inf
    checks = _check_range(P, L, C, R_min, R_max, rel_check)
    return RangeResult(R_hat=float(R_hat), R_min=float(R_min), R_max=float(R_max),
                       checked=all(checks.values()),
                       details={"method": "closed form (A affine in 1/R)",
                                "eig_M1": lam.tolist(), "checks": checks,
                                "rel_check": rel_check})


def _check_range(P, L, C, R_min, R_max, rel, A_of=None):
    def eig(R):
        return lyapunov_max_eig(P, R, L, C, A_of=A_of)

    checks: dict[str, bool] = {}
    if R_min > 0:
        checks["certified_just_above_R_min"] = eig(R_min * (1 + rel)) < 0
        checks["not_certified_just_below_R_min"] = eig(R_min * (1 - rel)) >= 0
    if math.isfinite(R_max):
        checks["certified_just_below_R_max"] = eig(R_max * (1 - rel)) < 0
        checks["not_certified_just_above_R_max"] = eig(R_max * (1 + rel)) >= 0
    return {k: bool(v) for k, v in checks.items()}


def _range_by_bisection(P, R_hat, L, C, g_hat, rel, A_of=None):
    def ok(g):
        return g > 0 and lyapunov_max_eig(P, 1.0 / g, L, C, A_of=A_of) < 0

    # The certified set of g is an interval (A^T P + P A is affine in g); find a point in it.
    g0 = g_hat if ok(g_hat) else next(
        (1.0 / R for R in np.geomspace(1e-4, 1e5, 2000) if ok(1.0 / R)), None)
    if g0 is None:
        return RangeResult(float(R_hat), math.nan, math.nan, False,
                           {"method": "bisection",
                            "message": "P certifies no load R in [1e-4, 1e5] ohm"})

    def edge(direction):
        lo, hi = g0, g0
        step = g0
        for _ in range(200):
            hi = lo + direction * step
            if not ok(hi):
                break
            lo, step = hi, step * 2
        else:
            return None
        for _ in range(200):
            mid = 0.5 * (lo + hi)
            lo, hi = (mid, hi) if ok(mid) else (lo, mid)
        return lo

    g_hi, g_lo = edge(+1), edge(-1)
    R_min = 0.0 if g_hi is None else 1.0 / g_hi
    # an edge that runs into g = 0 (the load open) means no upper bound on R
    R_max = math.inf if (g_lo is None or g_lo <= 1e-9 * g0) else 1.0 / g_lo
    checks = _check_range(P, L, C, R_min, R_max, rel, A_of=A_of)
    return RangeResult(float(R_hat), float(R_min), float(R_max), all(checks.values()),
                       {"method": "bisection on the largest eigenvalue", "checks": checks})


# -- one P for a range of plants ---------------------------------------------------------------

@dataclass
class RobustResult:
    """A common Lyapunov matrix for a box of plants, or the reason there is none."""

    certified: bool
    status: str
    ranges: dict
    P: list | None
    decay_margin: float | None  # t in A_i^T P + P A_i <= -t I with P <= I
    decay_rate: float | None  # t / lambda_max(P): V = e^T P e decays at least this fast (1/s)
    verified_points: int
    worst_max_eig: float | None  # over the verification points (negative: certified)
    message: str = ""

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


def _vertices(ranges: dict[str, tuple[float, float]]):
    """Vertices of the box in (1/(R C), 1/C, 1/L): A = [[-w, c], [-l, 0]]."""
    R1, R2 = ranges["R"]
    L1, L2 = ranges["L"]
    C1, C2 = ranges["C"]
    ws = sorted({1.0 / (R2 * C2), 1.0 / (R1 * C1)})
    cs = sorted({1.0 / C2, 1.0 / C1})
    ls = sorted({1.0 / L2, 1.0 / L1})
    return [np.array([[-w, c], [-l, 0.0]]) for w in ws for c in cs for l in ls]


def robust_common_P(R=(40.0, 60.0), L=(450e-6, 450e-6), C=(2.5e-3, 2.5e-3), *,
                    solver: str = DEFAULT_SOLVER, n_check: int = 200,
                    min_decay_rate: float = 1e-3, seed: int = 0,
                    params=None) -> RobustResult:
    """One P with A^T P + P A < 0 for every plant in the box R x L x C.

    Maximizes t subject to 1e-9 I <= P <= I and A_v^T P + P A_v <= -t I at every vertex
    A_v of the box in (1/(R C), 1/C, 1/L) (which contains the plant set, so the vertex
    LMIs imply the condition everywhere in it). Then dV/dt <= -t |e|^2 <= -(t/lambda_max(P)) V
    for the homogeneous error dynamics, so t / lambda_max(P) is a certified decay rate of V.
    Certified when the solve is optimal, that rate is at least ``min_decay_rate`` (1/s),
    and the largest eigenvalue of A^T P + P A is negative at ``n_check`` random interior
    plants and every corner.

    With ``params`` (one system of any load type) the box is an interval of R, the other
    values the params' (A is affine in R or in 1/R, so its two ends are the vertices).
    """
    cp = _cvxpy()
    solver = _check_solver(cp, solver)
    ranges = {"R": tuple(map(float, R)), "L": tuple(map(float, L)), "C": tuple(map(float, C))}
    for name, (lo, hi) in ranges.items():
        if not (0 < lo <= hi < math.inf):
            raise ValueError(f"range {name} = {lo:g}:{hi:g} must satisfy 0 < low <= high")
    A_of = None
    if params is not None and not paper_circuit(params):
        if ranges["L"][0] != ranges["L"][1] or ranges["C"][0] != ranges["C"][1]:
            raise ValueError("ranges of L and C are for the paper's circuit (load R, r_L = 0): "
                             "give a range of R only")
        A_of = plant_A(params)
        verts = [A_of(ranges["R"][0]), A_of(ranges["R"][1])]
    else:
        verts = _vertices(ranges)
    n = verts[0].shape[0]
    P = cp.Variable((n, n), symmetric=True)
    t = cp.Variable()
    # P <= I normalizes the scale, so the maximal t is (close to) the certified decay rate
    cons = [P >> 1e-9 * np.eye(n), P << np.eye(n)]
    cons += [A.T @ P + P @ A << -t * np.eye(n) for A in verts]
    prob = cp.Problem(cp.Maximize(t), cons)
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", UserWarning)  # an inaccurate solve is reported
            prob.solve(solver=solver)
    except cp.error.SolverError as exc:
        return RobustResult(False, "solver_error", ranges, None, None, None, 0, None,
                            str(exc).split("\n")[0])
    if prob.status not in ("optimal", "optimal_inaccurate") or P.value is None:
        return RobustResult(False, prob.status, ranges, None, None, None, 0, None,
                            f"solver status {prob.status}")
    Pv = 0.5 * (P.value + P.value.T)
    rng = np.random.default_rng(seed)
    pts = [(rng.uniform(*ranges["R"]), rng.uniform(*ranges["L"]), rng.uniform(*ranges["C"]))
           for _ in range(n_check)]
    pts += [(r, l_, c) for r in ranges["R"] for l_ in ranges["L"] for c in ranges["C"]]
    worst = max(lyapunov_max_eig(Pv, r, l_, c, A_of=A_of) for r, l_, c in pts)
    margin = float(t.value)
    eig_P = np.linalg.eigvalsh(Pv)
    rate = margin / eig_P[-1]
    ok = (prob.status == "optimal" and rate >= min_decay_rate and worst < 0 and eig_P[0] > 0)
    msg = "certified" if ok else (f"not certified: status {prob.status}, decay rate "
                                  f"{rate:.3e} 1/s (needed {min_decay_rate:g}), worst max eig "
                                  f"{worst:.3e}")
    return RobustResult(bool(ok), prob.status, ranges, Pv.tolist(), margin, float(rate),
                        len(pts), worst, msg)


def largest_robust_range(R_nominal=50.0, L=450e-6, C=2.5e-3, *, rho_max=1e3,
                         iterations=30, solver: str = DEFAULT_SOLVER,
                         min_decay_rate: float = 1.0, params=None) -> dict[str, Any]:
    """Widest [R_nominal / rho, R_nominal * rho] with a certified common P (bisection on rho).

    A common P exists for every bounded interval of R > 0, but its certified decay rate
    (see :func:`robust_common_P`) falls with the damping 1/(R_max C) of the lightest load;
    "certifiable" therefore means "with a decay rate of at least ``min_decay_rate`` 1/s",
    which is reported with the answer.
    """
    def ok(rho):
        return robust_common_P((R_nominal / rho, R_nominal * rho), (L, L), (C, C),
                               solver=solver, n_check=50, min_decay_rate=min_decay_rate,
                               params=params).certified

    base = {"R_nominal": R_nominal, "min_decay_rate": min_decay_rate, "rho_max": rho_max}
    if not ok(1.0 + 1e-9):
        return {**base, "rho": None, "R_min": None, "R_max": None, "certified": False}
    if ok(rho_max):
        return {**base, "rho": rho_max, "R_min": R_nominal / rho_max,
                "R_max": R_nominal * rho_max, "certified": True, "bounded_by_search": True}
    lo, hi = 1.0, rho_max
    for _ in range(iterations):
        mid = math.sqrt(lo * hi)
        lo, hi = (mid, hi) if ok(mid) else (lo, mid)
    return {**base, "rho": lo, "R_min": R_nominal / lo, "R_max": R_nominal * lo,
            "certified": True, "bounded_by_search": False}


# -- everything about one system, as the CLI reports it ---------------------------------------

def report(params, *, solver: str = DEFAULT_SOLVER, robust=(), largest_range: bool = False,
           min_decay_rate: float = 1.0, fixed_R_hat: float | None = None,
           plant_range: tuple[float, float] | None = None, empirical=None) -> dict[str, Any]:
    """The certificates of one system, combined (what ``hybrid-inverter certify`` prints).

    Args:
        params: one system (any load type): its controller's model is certified.
        robust: ``(name, low, high)`` ranges (R, L, C) for one common P.
        largest_range: also bisect for the widest [R / rho, R rho] with a common P.
        fixed_R_hat: a controller built for this R_hat: the plant loads it is certified for;
            with ``plant_range`` (low, high) whether that range is inside, with ``empirical``
            (the results of a 1-D sweep over R, as :func:`hybrid_inverter.sweeps.sweep.open_sweep`
            reads them, and the store's path) the tracked loads beside the certified ones.
    """

    d = _one(params)
    if circuits.is_parallel(params.flat()) and (robust or largest_range
                                                 or fixed_R_hat is not None):
        raise CertifyError("--robust, --largest-range and --fixed-controller certify one "
                           "inverter's P: not with n_inverters >= 2 or a line (without "
                           "them: the centralised law's P of the whole circuit)")
    load = plant.LOADS[int(d["load"])]
    if not load.covered and (robust or largest_range or fixed_R_hat is not None):
        raise CertifyError(f"--robust, --largest-range and --fixed-controller certify a "
                           f"common P over linear plants A(R): not with load = {load.name} "
                           "(no theorem covers it; without them: its controller's model)")
    result: dict[str, Any] = certify_P(solver=solver, params=params).to_dict()
    if robust:
        ranges = {"R": (d["R"], d["R"]), "L": (d["L"], d["L"]), "C": (d["C"], d["C"])}
        for name, lo, hi in robust:
            ranges[name] = (lo, hi)
        result["robust"] = robust_common_P(ranges["R"], ranges["L"], ranges["C"], solver=solver,
                                           min_decay_rate=min_decay_rate,
                                           params=params).to_dict()
    if largest_range:
        result["largest_robust_range"] = largest_robust_range(
            d["R"], d["L"], d["C"], solver=solver, min_decay_rate=min_decay_rate,
            params=params)
    if fixed_R_hat is not None:

        fixed = Params.create({**{k: v for k, v in d.items() if k != "f"},
                               "R_hat": fixed_R_hat})
        rng = fixed_controller_range(fixed_R_hat, params=fixed)
        out = rng.to_dict()
        if empirical is not None:
            ds, path = empirical
            out["empirical"] = empirical_range(ds, rng, path)
        if plant_range is not None:
            lo, hi = plant_range
            out["plant_range"] = [lo, hi]
            out["plant_range_certified"] = bool(rng.R_min < lo and hi < rng.R_max)
        result["fixed_controller"] = out
    result["all_certified"] = all_certified(result)
    return result


def all_certified(result: dict[str, Any]) -> bool:
    """Whether every certificate a :func:`report` asked for holds: P, the common P of
    ``--robust``, the widest range's, the fixed controller's check on both sides and its
    plant range (the CLI's exit status is 0 only then)."""
    ok = bool(result["certified"])
    for key in ("robust", "largest_robust_range"):
        if key in result:
            ok &= bool(result[key]["certified"])
    f = result.get("fixed_controller")
    if f is not None:
        ok &= bool(f["checked"]) and bool(f.get("plant_range_certified", True))
    return ok


def empirical_range(ds, rng: RangeResult, path="") -> dict[str, Any]:
    """The tracked plant loads of a 1-D sweep over R (its results ``ds``, read from the
    store at ``path``), beside the certified range.

    Raises ValueError (one line) when ``ds`` is not a complete 1-D sweep over R.
    """
    if list(ds["tracked"].dims) != ["R"]:
        raise ValueError(f"--empirical {path}: needs a 1-D sweep over R (it has axes "
                         f"{', '.join(ds['tracked'].dims)})")
    R = np.asarray(ds["R"].values)
    tracked = np.asarray(ds["tracked"].values, bool)
    if np.any(np.asarray(ds["status"].values) < 0):
        raise ValueError(f"--empirical {path}: the sweep is not complete")
    inside = (R > rng.R_min) & (R < rng.R_max)
    return {
        "store": str(path),
        "tracked_R_min": float(R[tracked].min()) if tracked.any() else None,
        "tracked_R_max": float(R[tracked].max()) if tracked.any() else None,
        "n_points": int(R.size),
        "certified_and_tracked": int(np.sum(inside & tracked)),
        "certified_not_tracked": int(np.sum(inside & ~tracked)),
        "tracked_not_certified": int(np.sum(~inside & tracked)),
        "neither": int(np.sum(~inside & ~tracked)),
    }


def certify_centralised(sol, alpha=1.0, **kw) -> CertificateResult:
    """Certify the centralised law's P of parallel inverters with cvxpy (a
    :class:`LyapunovSDP` on the N-inverter A of ``sol``, a
    :class:`hybrid_inverter.model.circuits.Centralised`)."""

    P0 = sol.P if sol.status == Status.OK else None
    return LyapunovSDP(**kw).solve_matrix(sol.A, alpha, P0,
                                          {"n_inverters": int(sol.B.shape[1])})


# -- the certified bound of the sampled law with a P chosen by an SDP -------------------------

@dataclass(frozen=True)
class SampledP:
    """The certified bound of the sampled law with an analysis matrix P_a chosen by an SDP
    (:func:`sampled_P`), verified by :func:`hybrid_inverter.model.certificate.sampled_bound`."""

    error: float  # the ultimate bound on |v_C - v_C_ref| (V) with P_a (inf: none)
    law_error: float  # the same with the law's own P
    P: np.ndarray | None  # P_a (None: the SDP found none better than the law's P)
    mu: float
    gamma: float
    solves: int  # SDPs solved
    improved: bool  # P_a's verified bound is below the law's

    def to_dict(self) -> dict[str, Any]:
        return {"error": self.error, "law_error": self.law_error,
                "P": None if self.P is None else self.P.tolist(), "mu": self.mu,
                "gamma": self.gamma, "solves": self.solves, "improved": self.improved}


def sampled_P(A, B, P, K, u_bar, T, band=0.0, *, solver: str = DEFAULT_SOLVER) -> SampledP:
    """Route (3) of DESIGN.md 5.7: a better P for the certified bound of one system.

    The bound of :mod:`hybrid_inverter.model.certificate` holds for any W = e^T P_a e with
    P_a B = P B (the law's sigma = K e is then the cross term's): for the law's lambdas and
    rate mu scaled over a small grid, cvxpy minimises (P_a^-1)_11 subject to
    Q_a - T lambda_1 N - E lambda_2 I >= mu P_a and P_a B = K^T (N = sum_j (1 + u_bar_j)
    (K_j A)^T K_j A and E = sum_j (1 + u_bar_j) eps_j, the certificate's; one term per
    bridge of parallel inverters; the bound^2 is c (P_a^-1)_11 / mu).  The best P_a is then
    certified afresh by ``sampled_bound`` in float64 (which also charges the solver's
    residual in P_a B = K^T to the bound), so the SDP's accuracy never enters the result.
    For the two-state R load P_a B = P B leaves one entry free within a narrow range, and
    the law's P is already close to the best; with the RL and RLC loads (three states)
    there are three (for Table I's RL load at 1 MHz it cuts the bound from 7,272 V to
    1,079 V)."""
    cp = _cvxpy()
    solver = _check_solver(cp, solver)
    A, B, P, K = (np.asarray(v, np.float64) for v in (A, B, P, K))
    n = A.shape[0]
    B = B.reshape(n, -1)  # (n, N): one column per bridge
    K = K.reshape(B.shape[1], n)
    u_bar = np.broadcast_to(np.asarray(u_bar, np.float64), (B.shape[1],))[None]
    band = np.broadcast_to(np.asarray(band, np.float64), (B.shape[1],))[None]
    one = certificate.sampled_bound(A[None], B[None], P[None], u_bar, T, band, K=K[None])
    law_error = float(one.error[0])
    if not np.isfinite(law_error):
        return SampledP(law_error, law_error, None, float("nan"), float("inf"), 0, False)
    l1, l2 = one.lam[0]
    mu0 = float(one.mu[0])
    N, E = (v[0] for v in certificate.weighted((K @ A)[None], one.eps, u_bar))  # its own
    Pa = cp.Variable((n, n), symmetric=True)
    rho = cp.Variable((1, 1))
    mu, a1, a2 = cp.Parameter(nonneg=True), cp.Parameter(nonneg=True), cp.Parameter(nonneg=True)
    e1 = np.zeros((n, 1))
    e1[0, 0] = 1.0
    Qa = -(A.T @ Pa + Pa @ A)
    M = Qa - T * a1 * N - E * a2 * np.eye(n) - mu * Pa
    prob = cp.Problem(cp.Minimize(rho[0, 0]), [0.5 * (M + M.T) >> 0, Pa @ B == K.T,
                                               cp.bmat([[Pa, e1], [e1.T, rho]]) >> 0])
    best, solves = None, 0
    for fm in (0.5, 0.75, 0.9, 1.0, 1.1, 1.3):
        for f1 in (0.3, 1.0, 3.0):
            for f2 in (0.3, 1.0, 3.0):
                mu.value, a1.value, a2.value = fm * mu0, f1 * l1, f2 * l2
                with warnings.catch_warnings():
                    warnings.simplefilter("ignore")
                    try:
                        prob.solve(solver=solver)
                    except Exception:  # a failed solve is no candidate  # noqa: BLE001
                        continue
                solves += 1
                if prob.status not in ("optimal", "optimal_inaccurate") or Pa.value is None:
                    continue
                cand = 0.5 * (Pa.value + Pa.value.T)
                if np.linalg.eigvalsh(cand)[0] <= 0:
                    continue
                got = certificate.sampled_bound(A[None], B[None], cand[None], u_bar, T, band,
                                                K=K[None])
                if best is None or got.error[0] < best[1].error[0]:
                    best = (cand, got)
    if best is None or not best[1].error[0] < law_error:
        return SampledP(law_error, law_error, None, mu0, float(one.gamma[0]), solves, False)
    cand, got = best
    return SampledP(float(got.error[0]), law_error, cand, float(got.mu[0]),
                    float(got.gamma[0]), solves, True)

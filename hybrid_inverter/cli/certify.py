"""``certify``: cvxpy certificates of P, robust ranges, a fixed controller, maps."""

from __future__ import annotations

import argparse

from ..analysis import certify as cert
from ..model.params import Params, parse_value
from ..sweeps.certify import certify_sampled, certify_sweep
from ..sweeps.spec import load_spec
from ..sweeps.sweep import open_sweep
from ..util import jsonio
from ._common import PROG, UsageError, parse_range, parse_sets

CERTIFY_HELP = f"""\
Certify the closed-form Lyapunov matrix P(R, L, C, alpha) independently: cvxpy solves
A^T P + P A = -alpha I, P > 0 as an SDP (Clarabel), and the two are compared.  Then
go where the paper stops: one P for a whole range of loads (--robust), the widest such
range around the nominal R (--largest-range), and the plant loads for which a controller
built for R_hat stays certified (--fixed-controller).

--sampled: the certified ultimate bound on |v_C - v_C_ref| of the sampled law at f_s, with
its delay, dwell and hysteresis (a theorem: hybrid_inverter.model.certificate), the law's P
and a P chosen by an SDP, the time to reach it from the run's start, and the witness below
which no bound that knows the reference only by V_m ||Gamma|| can go.  Its exit status is
0 when a bound below V_m is certified, 1 when the bound is vacuous (not below V_m), there
is none, or the argument does not apply.

exit status: 0 when every certificate asked for holds (P, and the common P of --robust,
the range of --largest-range, the fixed controller's range and --plant-range where
given); 1 when any does not (the output says which); 2 for bad input.

examples:
  {PROG} certify
  {PROG} certify --set R=80 --json
  {PROG} certify --robust R=30:80 --largest-range
  {PROG} certify --fixed-controller R_hat=50 --plant-range R=10:90
  {PROG} certify --spec sweeps/map_r_omega.toml --out runs/r_omega
  {PROG} certify --sampled --set R=2
"""


def register(sub) -> None:
    """Add the command's parser to ``sub``."""
    ce = sub.add_parser("certify", help="certify the Lyapunov matrix P with an SDP (cvxpy)",
                        description=CERTIFY_HELP,
                        formatter_class=argparse.RawDescriptionHelpFormatter)
    ce.add_argument("--set", action="append", default=[], metavar="NAME=VALUE",
                    help="override a parameter (repeatable)")
    ce.add_argument("--robust", action="append", default=[], metavar="NAME=LOW:HIGH",
                    help="find one P for a range of R (and L, C): e.g. R=30:80")
    ce.add_argument("--largest-range", action="store_true",
                    help="bisect for the widest [R/rho, R*rho] with a common P")
    ce.add_argument("--min-decay-rate", type=float, default=1.0, metavar="RATE",
                    help="decay rate (1/s) a common P must certify (default 1)")
    ce.add_argument("--fixed-controller", default=None, metavar="R_hat=VALUE",
                    help="a controller built for R_hat: the plant loads it is certified for")
    ce.add_argument("--plant-range", default=None, metavar="R=LOW:HIGH",
                    help="with --fixed-controller: also check this plant range")
    ce.add_argument("--empirical", default=None, metavar="DIR",
                    help="with --fixed-controller: a sweep store over plant R (R_hat fixed) "
                         "to report the empirically tracked range beside the certified one")
    ce.add_argument("--spec", default=None, metavar="SPEC",
                    help="certify every grid point of a sweep spec into --out")
    ce.add_argument("--out", default=None, metavar="DIR",
                    help="with --spec: the sweep store to add certificates to")
    ce.add_argument("--slow-feedback", action="store_true",
                    help="with --sampled: refine the DP by the slow-feedback game (minutes; "
                         "Table I: 38.01 V)")
    ce.add_argument("--no-dp", action="store_true",
                    help="with --sampled: skip the band bound's refinement by dynamic "
                         "programming (tens of seconds)")
    ce.add_argument("--sampled", action="store_true",
                    help="the certified ultimate bound of the sampled law at f_s (DESIGN.md "
                         "5.7)")
    ce.add_argument("--solver", default="CLARABEL", help="cvxpy solver (default CLARABEL)")
    ce.add_argument("--json", action="store_true", help="print the results as JSON")
    ce.set_defaults(func=_cmd_certify)


def _cmd_certify(args) -> int:

    values = parse_sets(args.set)
    params = Params.create(values)
    robust = [parse_range(r, "--robust") for r in args.robust]
    if not (0 < args.min_decay_rate < float("inf")):
        raise UsageError(f"--min-decay-rate {args.min_decay_rate:g}: must be > 0")
    fixed_R_hat = None
    if args.fixed_controller is not None:
        name, sep, text = args.fixed_controller.partition("=")
        if name.strip() != "R_hat" or not sep:
            raise UsageError(f"--fixed-controller {args.fixed_controller!r}: expected "
                             "R_hat=VALUE")
        fixed_R_hat = parse_value("R_hat", text)
        Params.create({**values, "R_hat": fixed_R_hat})  # checked before any work
    plant_range = parse_range(args.plant_range, "--plant-range") if args.plant_range else None
    if plant_range is not None and fixed_R_hat is None:
        raise UsageError("--plant-range needs --fixed-controller R_hat=VALUE")
    if args.empirical is not None and fixed_R_hat is None:
        raise UsageError("--empirical needs --fixed-controller R_hat=VALUE")
    if args.spec is not None and args.out is None:
        raise UsageError("--spec needs --out DIR (the sweep store to add certificates to)")
    if (args.no_dp or args.slow_feedback) and not args.sampled:
        raise UsageError("--no-dp and --slow-feedback go with --sampled")
    if args.no_dp and args.slow_feedback:
        raise UsageError("--slow-feedback refines the DP: not with --no-dp")
    if args.sampled and (robust or args.largest_range or fixed_R_hat is not None
                         or args.spec is not None or args.empirical is not None):
        raise UsageError("--sampled certifies one system's sampled law: not with --robust, "
                         "--largest-range, --fixed-controller, --empirical or --spec")
    try:
        if args.sampled:
            result = certify_sampled(params, solver=args.solver, dp=not args.no_dp,
                                     slow_feedback=args.slow_feedback)
            print(jsonio.dumps(result, indent=2) if args.json else _format_sampled(result))
            return 0 if result["status"] == "certified" else 1
        if args.spec is not None:

            spec = load_spec(args.spec, overrides=values)
            summary = certify_sweep(spec, args.out, solver=args.solver)
            out = {"spec": args.spec, "out": args.out, **summary}
            print(jsonio.dumps(out, indent=2) if args.json else _format_map_summary(out))
            return 0
        empirical = None
        if args.empirical is not None:  # the tracked loads of a 1-D sweep over R
            empirical = (open_sweep(args.empirical).load(), args.empirical)
        result = cert.report(params, solver=args.solver, robust=robust,
                             largest_range=args.largest_range,
                             min_decay_rate=args.min_decay_rate, fixed_R_hat=fixed_R_hat,
                             plant_range=plant_range[1:] if plant_range else None,
                             empirical=empirical)
    except cert.CertifyError as exc:
        raise UsageError(str(exc)) from None
    if args.json:
        print(jsonio.dumps(result, indent=2))
    else:
        print(_format_certificate(result))
    return 0 if result["all_certified"] else 1


def _format_certificate(r: dict) -> str:
    p = r["parameters"]
    def fmt(M):
        return "[" + ", ".join("[" + ", ".join(f"{x:.10g}" for x in row) + "]" for row in M) + "]"

    shown = ", ".join(f"{k} = {v}" if isinstance(v, str) else f"{k} = {v:g}"
                      for k, v in p.items())
    lines = [f"Lyapunov certificate for {shown} (the controller's model)"]
    if r["P_closed_form"] is not None:
        lines.append(("  P closed form   = " if "R" in p else "  P (Lyapunov)    = ")
                     + fmt(r["P_closed_form"]))
    if r["P_certified"] is not None:
        lines += [f"  P from the SDP  = {fmt(r['P_certified'])}",
                  f"  relative difference ||P_sdp - P||/||P|| = {r['relative_difference']:.3e}",
                  f"  residual ||A^T P + P A + alpha I||/alpha = {r['residual']:.3e}",
                  "  eig(A^T P + P A) = " + ", ".join(f"{x:.10g}" for x in r["eig_lyapunov"]),
                  "  eig(P)           = " + ", ".join(f"{x:.6g}" for x in r["eig_P"])]
    lines.append(f"  solver {r['solver']}, status {r['status']}, tolerances "
                 f"residual <= {r['tolerances']['residual_tol']:g}: "
                 + ("CERTIFIED" if r["certified"] else f"NOT certified ({r['message']})"))
    if "robust" in r:
        b = r["robust"]
        rng = ", ".join(f"{k} in [{lo:g}, {hi:g}]" for k, (lo, hi) in b["ranges"].items()
                        if lo != hi) or "a single plant"
        lines.append(f"common P for {rng}: " + (
            f"CERTIFIED, decay rate of V >= {b['decay_rate']:.4g} 1/s, checked at "
            f"{b['verified_points']} plants (worst max eig {b['worst_max_eig']:.3g})"
            if b["certified"] else f"NOT certified ({b['message']})"))
    if "largest_robust_range" in r:
        g = r["largest_robust_range"]
        if g["certified"]:
            lines.append(f"widest certified range around R = {g['R_nominal']:g}: "
                         f"[{g['R_min']:.4g}, {g['R_max']:.4g}] ohm (rho = {g['rho']:.4g}, "
                         f"decay rate >= {g['min_decay_rate']:g} 1/s)"
                         + (" (the search bound)" if g.get("bounded_by_search") else ""))
        else:
            lines.append("no common P even for the nominal load at that decay rate")
    if "fixed_controller" in r:
        f = r["fixed_controller"]
        hi = "inf" if f["R_max"] is None else f"{f['R_max']:.6g}"
        lines.append(f"controller built for R_hat = {f['R_hat']:g}: A(R)^T P + P A(R) < 0 for "
                     f"plant R in ({f['R_min']:.4g}, {hi}) ohm "
                     f"({'checked on both sides' if f['checked'] else 'CHECK FAILED'})")
        if "empirical" in f:
            e = f["empirical"]
            lines.append(f"  sweep {e['store']}: tracked for R in [{e['tracked_R_min']}, "
                         f"{e['tracked_R_max']}] ohm; of {e['n_points']} loads "
                         f"{e['certified_and_tracked']} certified and tracked, "
                         f"{e['certified_not_tracked']} certified but not tracked, "
                         f"{e['tracked_not_certified']} tracked but not certified, "
                         f"{e['neither']} neither")
        if "plant_range" in f:
            lo, hi2 = f["plant_range"]
            lines.append(f"  plant range [{lo:g}, {hi2:g}]: "
                         + ("certified" if f["plant_range_certified"] else "NOT certified"))
    return "\n".join(lines)


def _each(values, fmt: str) -> str:
    """One value per inverter: the one of a single bridge, else the list."""
    text = [format(v, fmt) for v in values]
    return text[0] if len(text) == 1 else "(" + ", ".join(text) + ")"


def _format_sampled(r: dict) -> str:
    shown = ", ".join(f"{k} = {v}" if isinstance(v, str) else f"{k} = {v:g}"
                      for k, v in r["parameters"].items())
    lines = [f"Certified bound of the sampled law for {shown}", f"  status: {r['status']}"
             + (f" ({r['reason']})" if r.get("reason") else "")]
    if r["error"] is None:
        return "\n".join(lines)
    g, s = r["ingredients"], r["sdp"]
    lines += [(f"  |v_C - v_C_ref| <= {r['error']:.4g} V once entered, from any start"
               if r["best_by"] in ("the law's P", "the SDP's P") else
               f"  limsup |v_C - v_C_ref| at the samples <= {r['error']:.4g} V (by "
               f"{r['best_by']}: for a trajectory that reaches the band)")
              + f" (V_m = {r['V_m']:g} V)",
              f"    with the law's P (whatever the start) {r['law_error']:.4g} V; with a P "
              f"chosen by an SDP "
              f"{s['error']:.4g} V ({s['solves']} SDPs"
              + ("" if s["improved"] else ", none better") + ")",
              _format_band(r["band"]), _format_dp(r["dp"]),
              f"  from this run's start (W(0) = {g['W0']:.4g}): within "
              f"{100 * ((1 + r['eta']) ** 0.5 - 1):.2g} % of the law's P bound after "
              f"{r['entry_time']:.4g} s",
              f"  ingredients: u_bar = V_m ||Gamma|| = {_each(g['u_bar'], '.4g')}, decision "
              f"age T = {g['T']:.4g} s, band = {_each(g['band'], '.4g')}, mu = "
              f"{g['mu']:.4g} 1/s, gamma = {g['gamma']:.4g}, eps = {_each(g['eps'], '.3g')}, "
              f"c0 = {_each(g['c0'], '.3g')}"]
    f = r.get("floor")
    if f is not None:
        lines.append(f"  no bound that knows the reference only by u_bar can be below "
                     f"{f['floor']:.4g} V: a disturbance within it holds the error there "
                     f"(hybrid_inverter.analysis.robust_floor, {f['t_end']:g} s; the band's "
                     "bounds use the sinusoid itself, so they can)"
                     if f["floor"] is not None else f"  (no witness: {f['reason']})")
    return "\n".join(lines)


def _format_band(b: dict) -> str:
    if b["error"] is None:
        return f"    from the quasi-sliding band: none ({b['reason']})"
    s = b["sums"]
    return (f"    from the quasi-sliding band (at the samples, for a trajectory in it whose "
            f"transient keeps |v| < 1) {b['error']:.4g} V = periodic "
            f"{b['periodic']:.4g} V + rotation {b['rotation']:.4g} V (|v| <= "
            f"{b['v_bar']:.4g}, g = {b['g']:.4g}, S = {s['S']:.4g}, S_h = {s['S_h']:.4g}; "
            f"hybrid_inverter.analysis.band)")


def _format_dp(d: dict) -> str:
    if d["error"] is None:
        return f"    refined by the rotation's worst case (a DP): none ({d['reason']})"
    return (f"    refined by the rotation's worst case (a DP over {d['period']:,} samples x "
            f"{d['cells']} phase cells, {len(d['steps'])} steps"
            + (f", then {len(d['feedback'])} of the slow-feedback game" if d["feedback"] else "")
            + f", {d['seconds']:.0f} s) "
            f"{d['error']:.4g} V (|v - v_ref| <= {d['delta']:.4g}; "
            "hybrid_inverter.analysis.band_dp)")


def _format_map_summary(s: dict) -> str:
    return (f"certified {s['n_points']:,} grid points of {s['spec']} into {s['out']} "
            f"({s['n_unique']} distinct SDPs, solver {s['solver']}): P certified at "
            f"{s['n_P_certified']}, plant certified at {s['n_plant_certified']}, "
            f"stable by certificate at {s['n_certified_stable']}; max relative difference "
            f"to the closed form {s['max_relative_difference']:.2e}")

"""``hybrid-inverter info``: the machine as the tool sees it."""

from __future__ import annotations

from ..sim.info import format_info, info
from ..util import jsonio


def register(sub) -> None:
    p = sub.add_parser("info", help="versions, JAX devices, the engine auto picks and why, "
                       "the numba cache, whether the GPU kernel lowers for CUDA")
    p.add_argument("--json", action="store_true", help="print the report as JSON")
    p.add_argument("--no-lowering", action="store_true",
                   help="skip the CUDA lowering check (about a second)")
    p.set_defaults(func=_cmd_info)


def _cmd_info(args) -> int:

    rep = info(lowering=not args.no_lowering)
    print(jsonio.dumps(rep, indent=2) if args.json else format_info(rep))
    lowers = rep.get("pallas_cuda", {}).get("lowers", True)
    return 0 if lowers else 1

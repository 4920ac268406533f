"""Optional CI step: the Pallas engine's kernels compiled for an H100 (sm_90a), no GPU needed.

Needs JAX's CUDA plugin (``pip install jax-cuda12-plugin==V jax-cuda12-pjrt==V
nvidia-cuda-nvcc-cu12``, V the installed jax's version; ``jax[cuda12]`` has them).  It
lowers each kernel variant (a span in and before the tracking window, recording a trace,
every load family, every layer, parallel inverters) to Triton for CUDA, compiles the
Triton module to PTX with the plugin's compiler, and, where ptxas is installed (the
nvidia-cuda-nvcc wheel has it), assembles it and reports registers and spills.  Fails if
a variant does not lower or compile, spills registers or uses more than 128 registers a
thread (``--max-registers``): then 65,536 systems do not fit one wave
of an H100's 132 SMs (65,536 registers each).

    JAX_SKIP_CUDA_CONSTRAINTS_CHECK=1 python .ci/ptx_check.py [--out ptx.json]

(the variable lets the plugin load on a machine without a CUDA driver; compiling to PTX
needs none).
"""

from __future__ import annotations

import argparse
import io
import json
import re
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path


def ptxas_path() -> str | None:
    import nvidia.cuda_nvcc as nvcc  # the plugin's CUDA toolkit wheel

    for base in getattr(nvcc, "__path__", []):
        found = Path(base) / "bin" / "ptxas"
        if found.exists():
            return str(found)
    return shutil.which("ptxas")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", help="write the report as JSON here")
    ap.add_argument("--ptx-dir", help="also write each variant's PTX into this folder")
    ap.add_argument("--max-registers", type=int, default=128,
                    help="fail above this many registers a thread (default 128)")
    ap.add_argument("--arch", default="9.0", help="compute capability (default 9.0: H100)")
    ap.add_argument("--only", default=None, metavar="TEXT",
                    help="check only the variants whose name contains TEXT")
    args = ap.parse_args()

    import jax
    from jax._src.lib import triton
    from jax._src.pallas.triton import pallas_call_registration as registration

    jax.devices()  # initialises the CUDA plugin, which registers the Triton compiler
    if not triton.has_compilation_handler("CUDA"):
        print("no Triton compiler for CUDA: install jax-cuda12-plugin and jax-cuda12-pjrt "
              "(the installed jax's version)")
        return 2

    from hybrid_inverter import Params
    from hybrid_inverter.sim import program
    from hybrid_inverter.sim.engines import pallas_gpu

    captured = {}
    lower = registration.lowering.lower_jaxpr_to_triton_module

    def spy(*a, **k):  # the Triton module the lowering makes, before it is serialised
        captured["module"] = lower(*a, **k)
        return captured["module"]

    registration.lowering.lower_jaxpr_to_triton_module = spy
    P = Params.create
    three = P(t_end=1e-5, n_inverters=3, r_L=0.1, coordination="centralised")
    lines = P(t_end=1e-5, n_inverters=2, R_line=0.1, L_line=1e-4, k_p=0.01)
    variants = {  # name: (program, trace every, the tracking window's kernel)
        "span": (None, 0, True),
        "span, before the window": (None, 0, False),
        "trace": (None, 100, True),
        "droop": (P(t_end=1e-5, k_p=0.01), 0, True),
        "RL, delay 2, dwell 3": (P(t_end=1e-5, load="RL", delay=2, dwell=3), 0, True),
        "RLC, hysteresis, noise": (P(t_end=1e-5, load="RLC", hysteresis=0.5, noise_v=0.1),
                                   0, True),
        "rectifier_ls, feedforward": (P(t_end=1e-5, load="rectifier_ls",
                                        controller="feedforward"), 0, True),
        "estimator": (P(t_end=1e-5, estimator="on"), 0, True),
        "3 inverters, centralised": (three, 0, True),
        "2 inverters, lines, droop": (lines, 0, True),
        "3 inverters, centralised, before the window": (three, 0, False),
        "2 inverters, lines, droop, before the window": (lines, 0, False),
    }
    ptxas = ptxas_path()
    report, ok = {"jax": jax.__version__, "arch": args.arch, "variants": {}}, True
    for name, (params, every, window) in variants.items():
        if args.only is not None and args.only not in name:
            continue
        row: dict = {}
        try:
            prog = None if params is None else program.build(params)
            text = pallas_gpu.lower_for_cuda(prog, window=window, save_every=every)
            row["lowers"] = pallas_gpu.TRITON_CALL in text
            buf = io.BytesIO()
            captured["module"].module.operation.write_bytecode(buf)
            res = triton.compile("CUDA", buf.getvalue(), args.arch,
                                 num_warps=pallas_gpu.BLOCK // 32, num_ctas=1, num_stages=1)
            row["ptx_bytes"] = len(res.asm)
            if args.ptx_dir:
                Path(args.ptx_dir).mkdir(parents=True, exist_ok=True)
                stem = re.sub(r"[^A-Za-z0-9]+", "_", name).strip("_")
                (Path(args.ptx_dir) / f"{stem}.ptx").write_text(res.asm)
            row["ptx_head"] = [ln for ln in res.asm.splitlines()
                               if ln.startswith((".version", ".target", ".visible"))]
            if ptxas:
                with tempfile.TemporaryDirectory() as tmp:
                    src = Path(tmp) / "k.ptx"
                    src.write_text(res.asm)
                    arch = "sm_" + args.arch.replace(".", "") + ("a" if args.arch == "9.0" else "")
                    out = subprocess.run([ptxas, f"-arch={arch}", "-v", str(src), "-o",
                                          str(Path(tmp) / "k.cubin")], capture_output=True,
                                         text=True, check=True).stderr
                row["registers"] = int(re.search(r"Used (\d+) registers", out).group(1))
                row["spill_bytes"] = sum(int(x) for x in re.findall(r"(\d+) bytes spill", out))
        except Exception as exc:  # noqa: BLE001 - reported, then the step fails
            row["error"] = f"{type(exc).__name__}: {exc}".splitlines()[0]
        good = (row.get("lowers") and "error" not in row and not row.get("spill_bytes")
                and row.get("registers", 0) <= args.max_registers)
        ok &= bool(good)
        report["variants"][name] = row
        regs = (f", {row['registers']} registers, {row['spill_bytes']} bytes spilled"
                if "registers" in row else "")
        print(f"{'ok  ' if good else 'FAIL'} {name}: "
              + (row.get("error") or f"Triton custom call, {row['ptx_bytes']:,} bytes of PTX"
                 f"{regs}"))
    if args.out:
        Path(args.out).write_text(json.dumps(report, indent=2))
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())

"""Optional CI step: the Pallas engine's kernels compiled for an H100 (sm_90a), no GPU needed.

Needs JAX's CUDA plugin (``pip install "jax[cuda12]==<the installed jax>"``): it lowers each
kernel variant (plain span; recording a trace; droop; RL load with delay and dwell) to Triton
for CUDA, compiles the Triton module to PTX with the plugin's compiler, and, where ptxas is
installed (the plugin's nvidia-cuda-nvcc wheel has it), assembles it and reports registers
and spills.  Fails if a variant does not lower or compile, or spills registers.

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
    ap.add_argument("--arch", default="9.0", help="compute capability (default 9.0: H100)")
    args = ap.parse_args()

    import jax
    from jax._src.lib import triton
    from jax._src.pallas.triton import pallas_call_registration as registration

    jax.devices()  # initialises the CUDA plugin, which registers the Triton compiler
    if not triton.has_compilation_handler("CUDA"):
        print("no Triton compiler for CUDA: install jax[cuda12] (same version as jax)")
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
    variants = {
        "span": (None, 0),
        "trace": (None, 100),
        "droop": (Params.create(t_end=1e-5, k_p=0.01), 0),
        "RL, delay 2, dwell 3": (Params.create(t_end=1e-5, load="RL", delay=2, dwell=3), 0),
    }
    ptxas = ptxas_path()
    report, ok = {"jax": jax.__version__, "arch": args.arch, "variants": {}}, True
    for name, (params, every) in variants.items():
        row: dict = {}
        try:
            prog = None if params is None else program.build(params)
            text = pallas_gpu.lower_for_cuda(prog, save_every=every)
            row["lowers"] = pallas_gpu.TRITON_CALL in text
            buf = io.BytesIO()
            captured["module"].module.operation.write_bytecode(buf)
            res = triton.compile("CUDA", buf.getvalue(), args.arch,
                                 num_warps=pallas_gpu.BLOCK // 32, num_ctas=1, num_stages=1)
            row["ptx_bytes"] = len(res.asm)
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
        good = row.get("lowers") and "error" not in row and not row.get("spill_bytes")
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

"""What mjx_dlo's own Warp kernels ask of a GPU, read off the CUDA compiler without one.

    python benchmarks/kernel_resources.py OUT [--arch 90]

Each kernel that `mjx_dlo._warp_newton` adds to MuJoCo Warp's Newton solver (the structured
factorize-and-solve for the scene's plan, the pattern-only H = M fill, the zeroing before a
dense fallback) is compiled by Warp ahead of time to PTX for sm_ARCH (NVRTC, no driver needed)
and assembled by `ptxas -v`, which reports per thread: registers, stack frame (thread-local
arrays that live in local memory, i.e. in DRAM behind the L1), spill stores and loads.
A kernel that runs one thread per world, as the factorization does, is latency-bound at 4,096
worlds (about one warp per SM), so a stack frame means a memory round trip on its critical
path, and registers are what it should use.

Needs the CUDA toolkit's `ptxas` on PATH (not Warp's NVRTC alone). Where the ptxas is older
than Warp's NVRTC, the PTX's `.version` line is lowered to what that ptxas reads (the code for
sm_ARCH is the same; the line names the PTX ISA the text was written against); the rows say
which versions were used. Writes OUT/resources.json and OUT/resources.md.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import shutil
import subprocess
import sys
import tempfile

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from mjx_dlo.errors import InputError  # noqa: E402


def kernels() -> dict:
    """Name -> Warp kernel: mjx_dlo._warp_newton's kernels for the scene's Hessian plan."""
    from mjx_dlo import _warp_newton as wn
    from mjx_dlo.scene import build_model

    split = wn.plan(wn.hessian_pattern(build_model()))
    return {
        f"factorize_solve (band {split.bandwidth}, arrow {split.arrow_dofs})":
            wn._kernel(split.bandwidth, split.arrow_dofs),
        "pattern fill H = M": wn._fill_kernel(split),
        "zero outside the pattern": wn._zero_kernel(split),
    }


def _ptx_isa(ptxas: str) -> str:
    """The newest PTX ISA version `ptxas` reads, from its own error on an impossible one."""
    with tempfile.NamedTemporaryFile("w", suffix=".ptx", delete=False) as f:
        f.write(".version 99.9\n.target sm_90\n.address_size 64\n")
    out = subprocess.run([ptxas, "-arch=sm_90", f.name, "-o", os.devnull], capture_output=True, text=True)
    os.unlink(f.name)
    found = re.search(r"current version is '([\d.]+)'", out.stderr + out.stdout)
    if not found:
        raise InputError(f"cannot tell which PTX version {ptxas} reads: {out.stderr.strip()[:200]}")
    return found.group(1)


def resources(kernel, arch: int, ptxas: str, isa: str, workdir: str) -> dict:
    """ptxas -v's report on `kernel` compiled by Warp for sm_`arch`."""
    import warp as wp

    files = wp.compile_aot_module(kernel.module, arch=arch, module_dir=workdir, use_ptx=True)
    text = open(files[0], "rb").read().replace(b"\0", b"").decode()
    written = re.search(r"^\.version ([\d.]+)", text, re.M).group(1)
    if _version(written) > _version(isa):
        text = re.sub(r"^\.version [\d.]+", f".version {isa}", text, count=1, flags=re.M)
    ptx = os.path.join(workdir, "kernel.ptx")
    with open(ptx, "w") as f:
        f.write(text)
    out = subprocess.run([ptxas, "-v", f"-arch=sm_{arch}", ptx, "-o", os.devnull], capture_output=True, text=True)
    report = out.stderr + out.stdout
    if out.returncode:
        raise RuntimeError(f"ptxas failed on {kernel.key}: {report.strip()[:400]}")
    frame = re.search(r"(\d+) bytes stack frame, (\d+) bytes spill stores, (\d+) bytes spill loads", report)
    used = re.search(r"Used (\d+) registers", report)
    return {"registers": int(used.group(1)), "stack_bytes": int(frame.group(1)),
            "spill_store_bytes": int(frame.group(2)), "spill_load_bytes": int(frame.group(3)),
            "ptx_version_written": written, "ptx_version_assembled": min(written, isa, key=_version)}


def _version(v: str) -> tuple[int, ...]:
    return tuple(map(int, v.split(".")))


def main(argv=None) -> int:
    from mjx_dlo.cli import UsageError, _Parser, _positive

    p = _Parser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("out")
    p.add_argument("--arch", type=_positive(int), default=90, help="compute capability x 10 (90: H100, H200)")
    try:
        args = p.parse_args(argv)
        ptxas = shutil.which("ptxas")
        if ptxas is None:
            raise InputError("kernel_resources needs the CUDA toolkit's ptxas on PATH")
        import importlib.util

        if importlib.util.find_spec("warp") is None:
            raise InputError("kernel_resources needs warp-lang (pip install 'mujoco-mjx[warp]')")
        isa = _ptx_isa(ptxas)
    except (UsageError, InputError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    import warp as wp

    rows = []
    with tempfile.TemporaryDirectory() as work:
        for name, kernel in kernels().items():
            r = {"kernel": name, "arch": f"sm_{args.arch}", "warp": wp.config.version,
                 **resources(kernel, args.arch, ptxas, isa, os.path.join(work, str(len(rows))))}
            print(json.dumps(r), flush=True)
            rows.append(r)
    os.makedirs(args.out, exist_ok=True)
    with open(os.path.join(args.out, "resources.json"), "w") as f:
        json.dump(rows, f, indent=1)
    lines = [f"Per thread, compiled for sm_{args.arch} by Warp {wp.config.version}'s NVRTC, assembled by "
             f"`ptxas -v` (PTX {rows[0]['ptx_version_assembled']}):", "",
             "| kernel | registers | stack frame [B] | spill stores [B] | spill loads [B] |", "|---|---|---|---|---|"]
    lines += [f"| {r['kernel']} | {r['registers']} | {r['stack_bytes']} | {r['spill_store_bytes']} | "
              f"{r['spill_load_bytes']} |" for r in rows]
    with open(os.path.join(args.out, "resources.md"), "w") as f:
        f.write("\n".join(lines) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())

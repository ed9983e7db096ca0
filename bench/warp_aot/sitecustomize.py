"""Builds Warp's CUDA kernel cache for a GPU architecture while a program runs on the CPU.

A fresh GPU machine spends ~180-230 s of its first simulator build compiling MJX-Warp's
kernels (NVRTC, one module at a time): a third of a 10-minute device call. NVRTC needs no
GPU, so this hook compiles each Warp module that a CPU run launches once more, for the GPU,
into the kernel cache (``WARP_CACHE_PATH``), under the name the GPU run will look for.

Python imports ``sitecustomize`` at start-up from the first ``sys.path`` entry holding one, so
putting this folder first on ``PYTHONPATH`` hooks every Python process of a command:

    PYTHONPATH=$PWD/bench/warp_aot:$PWD WARP_CACHE_PATH=/tmp/warp_aot WARP_AOT_ARCH=90 \
      python launch/pretrain.py ...     # any run that steps and renders the simulator

The cache entry of a module is keyed by its content hash at the block size of the launch,
so the hook records the block size the CUDA launch would use (the launch's ``block_dim``,
else Warp's CUDA default 256) rather than the CPU's forced 1, and compiles the module as it
is at that launch (kernels defined later change a module's hash, as they do on the GPU).
What it cannot see: code that takes another branch on a CUDA device (MJX-Warp chooses some
block sizes and kernel variants by ``device.is_cuda``); those modules still compile on the
GPU, at the usual cost. The GPU loads a cached module only if its Warp version, the module
source, the options, the architecture and the output format (both are built) all match;
anything else is compiled as usual, so a stale or foreign cache costs nothing but its bytes.
``bench/NOTES.md`` records how many modules a GPU run then found cached.

Knobs: ``WARP_AOT_ARCH`` (90: H100 / H200; unset: the hook is off), ``WARP_AOT_FORMATS``
(``cubin,ptx``), ``WARP_AOT_LOG`` (a file that gets one line per compiled module and format).
"""

import os
import sys
import time


def _install(arch: int) -> None:
    import warp
    import warp._src.context as ctx

    original = ctx.launch
    seen: set[tuple[str, bytes]] = set()
    log_path = os.environ.get("WARP_AOT_LOG")
    # The GPU's Warp writes CUBIN when the driver is older than Warp's CUDA toolkit (the
    # device's 580 driver is CUDA 13.0, this Warp's NVRTC 13.x), else PTX: build both.
    formats = [f == "ptx" for f in os.environ.get("WARP_AOT_FORMATS", "cubin,ptx").split(",")]

    def _compile_for_gpu(kernel, block_dim) -> None:
        module = kernel.module
        bd = 256 if block_dim is None or int(block_dim) <= 0 else int(block_dim)
        key = (module.name, module.get_module_hash(bd))
        if key in seen:
            return
        seen.add(key)
        options = module.resolved_options[bd]
        out_dir = os.path.join(warp.config.kernel_cache_dir, module.get_module_identifier(bd))
        for use_ptx in formats:
            name = module._get_compile_output_name(
                None, output_arch=arch, use_ptx=use_ptx, block_dim=bd
            )
            t0 = time.perf_counter()
            try:
                built = module._compile(None, out_dir, name, arch, use_ptx=use_ptx, options=options)
            except Exception as e:  # never break the run that hosts the hook
                print(
                    f"warp_aot: {module.name} block_dim {bd}: {type(e).__name__}: {e}",
                    file=sys.stderr,
                )
                return
            if log_path:
                with open(log_path, "a") as f:
                    f.write(
                        f"{name}\tblock_dim={bd}\t{'compiled' if built else 'cached'}\t"
                        f"{time.perf_counter() - t0:.2f} s\n"
                    )

    def launch(kernel, dim, *args, **kwargs):
        result = original(kernel, dim, *args, **kwargs)
        # After the launch: a generic kernel's overload (part of its module's hash) exists now.
        _compile_for_gpu(kernel, kwargs.get("block_dim", args[10] if len(args) > 10 else None))
        return result

    ctx.launch = launch
    warp.launch = launch


_arch = os.environ.get("WARP_AOT_ARCH")
if _arch:
    try:
        _install(int(_arch))
    except ImportError:  # a process without Warp
        pass

"""Benchmark helpers shared by the ``bench/*.py`` scripts (no gam_jax imports).

``envinfo``: card, driver, clocks and library versions for every JSON record;
``timing``: per-call latency statistics and an SM-clock sampler; ``flops``: matmul FLOPs
counted from a function's jaxpr (shapes only, nothing allocated); ``summarize``: merges
the JAX and PyTorch inference records and prints the table ``device_bench.sh`` ends on.
"""

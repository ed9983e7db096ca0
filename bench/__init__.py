"""Benchmark helpers shared by the ``bench/*.py`` scripts.

``envinfo``: card, driver, clocks and library versions for every JSON record;
``timing``: per-call latency statistics, a time budget and an SM-clock sampler;
``stages``: progress lines with elapsed seconds and a JSON record rewritten after every
stage (a run cut at its limit keeps what it reached); ``fill``: random arrays in a
target's shapes and shardings, one small jit per distinct shape; ``summarize``: merges
the JAX and PyTorch inference records and prints the table ``device_bench.sh`` ends on.
FLOPs are counted by :mod:`gam_jax.utils.flops`.
"""

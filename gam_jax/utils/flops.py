"""Matmul FLOPs of a JAX function, counted from its jaxpr (shapes only).

Counts what the model's shapes demand, independent of the backend and of XLA's
``cost_analysis()`` (which under-counts through loops and custom calls): every
``dot_general`` is ``2 * batch * M * N * K`` and every convolution ``2 * outputs *
(kernel taps * input channels per group)``. Elementwise work (norms, softmax, RoPE) is
left out, as in the usual MFU convention.

Control flow: a ``cond`` counts its most expensive branch (the policy step's
steady-state path is its heavier branch), a ``scan`` its body times ``length``; a
``while`` loop's trip count is unknown, so its body is counted once and the result
says so (``while_loops`` > 0).

Used for MFU (``gam_jax.train.flops``) and the GPU benchmarks. It needs no backend: the
GPU's ``Lowered.cost_analysis()`` is ``None`` and the CPU's counts elementwise work too.

Example::

    import jax, jax.numpy as jnp
    from gam_jax.utils.flops import count_flops

    spec = jax.ShapeDtypeStruct((512, 1536), jnp.bfloat16)
    count_flops(lambda x, w: x @ w, spec, jax.ShapeDtypeStruct((1536, 4608), jnp.bfloat16))
    # FlopCount(total=7247757312, dot=7247757312, conv=0, while_loops=0)
"""

from __future__ import annotations

import dataclasses
import math

import jax


@dataclasses.dataclass(frozen=True)
class FlopCount:
    """FLOPs of one call: ``total = dot + conv``."""

    total: int
    dot: int
    conv: int
    while_loops: int = 0

    def __add__(self, other: FlopCount) -> FlopCount:
        return FlopCount(
            self.total + other.total,
            self.dot + other.dot,
            self.conv + other.conv,
            self.while_loops + other.while_loops,
        )

    def scale(self, k: int) -> FlopCount:
        return FlopCount(self.total * k, self.dot * k, self.conv * k, self.while_loops)


ZERO = FlopCount(0, 0, 0)


def _dot_flops(eqn) -> int:
    (lc, rc), (lb, rb) = eqn.params["dimension_numbers"]
    lhs = eqn.invars[0].aval.shape
    rhs = eqn.invars[1].aval.shape
    batch = math.prod(lhs[d] for d in lb)
    contract = math.prod(lhs[d] for d in lc)
    lhs_free = math.prod(s for d, s in enumerate(lhs) if d not in (*lc, *lb))
    rhs_free = math.prod(s for d, s in enumerate(rhs) if d not in (*rc, *rb))
    return 2 * batch * contract * lhs_free * rhs_free


def _conv_flops(eqn) -> int:
    rhs = eqn.invars[1].aval.shape
    out = eqn.outvars[0].aval.shape
    out_feature_dim = eqn.params["dimension_numbers"].rhs_spec[0]
    # Each output element takes (taps x input channels per group) multiply-adds.
    return 2 * math.prod(out) * (math.prod(rhs) // rhs[out_feature_dim])


def _sub_jaxprs(value):
    """Jaxprs held in one eqn param (a Jaxpr, a ClosedJaxpr, or a sequence of them)."""
    if hasattr(value, "eqns"):
        return [value]
    if hasattr(value, "jaxpr") and hasattr(value.jaxpr, "eqns"):
        return [value.jaxpr]
    if isinstance(value, tuple | list):
        return [j for v in value for j in _sub_jaxprs(v)]
    return []


def count_jaxpr(jaxpr) -> FlopCount:
    """FLOPs of an (open) jaxpr; see the module docstring for control flow."""
    total = ZERO
    for eqn in jaxpr.eqns:
        name = eqn.primitive.name
        if name == "dot_general":
            f = _dot_flops(eqn)
            total = total + FlopCount(f, f, 0)
        elif name == "conv_general_dilated":
            f = _conv_flops(eqn)
            total = total + FlopCount(f, 0, f)
        elif name == "cond":
            branches = [count_jaxpr(j) for j in _sub_jaxprs(eqn.params["branches"])]
            total = total + max(branches, key=lambda c: c.total)
        elif name == "scan":
            body = count_jaxpr(_sub_jaxprs(eqn.params["jaxpr"])[0])
            total = total + body.scale(int(eqn.params["length"]))
        elif name == "while":
            body = count_jaxpr(_sub_jaxprs(eqn.params["body_jaxpr"])[0])
            total = total + body + FlopCount(0, 0, 0, 1)
        else:
            # pjit, custom_jvp/vjp calls, remat, closed_call ...: count the inner jaxprs once.
            for value in eqn.params.values():
                for sub in _sub_jaxprs(value):
                    total = total + count_jaxpr(sub)
    return total


def count_flops(fn, *args) -> FlopCount:
    """FLOPs of ``fn(*args)``; args may be arrays or ``jax.ShapeDtypeStruct`` pytrees."""
    closed = jax.make_jaxpr(fn)(*args)
    return count_jaxpr(closed.jaxpr)

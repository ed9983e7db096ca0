"""FLOPs counted from jaxprs (gam_jax.utils.flops) and the model counts built on them.

None of this may depend on ``Lowered.cost_analysis()``: on the GPU it is None (the first
device run of the trainer's benchmark died on it), so the tests make it fail."""

import jax
import jax.numpy as jnp
import pytest

from gam_jax.models.gam import get_config
from gam_jax.train import flops as train_flops
from gam_jax.utils.flops import count_flops


@pytest.fixture
def no_cost_analysis(monkeypatch):
    """Every cost_analysis() raises, as a GPU's None would make a ``.get`` fail."""

    def boom(self, *a, **k):
        raise AssertionError("cost_analysis() must not be used")

    monkeypatch.setattr(jax.stages.Lowered, "cost_analysis", boom)
    monkeypatch.setattr(jax.stages.Compiled, "cost_analysis", boom)
    train_flops.depth_head_flops.cache_clear()
    yield
    train_flops.depth_head_flops.cache_clear()


def spec(*shape, dtype=jnp.float32):
    return jax.ShapeDtypeStruct(shape, dtype)


def test_matmul_conv_scan_counts():
    assert count_flops(lambda a, b: a @ b, spec(3, 5, 7), spec(7, 11)).total == 2 * 3 * 5 * 7 * 11

    def conv(x, w):
        dn = ("NHWC", "HWIO", "NHWC")
        return jax.lax.conv_general_dilated(x, w, (1, 1), "SAME", dimension_numbers=dn)

    c = count_flops(conv, spec(2, 8, 8, 4), spec(3, 3, 4, 6))
    assert (c.total, c.conv, c.dot) == (2 * 2 * 8 * 8 * 6 * 9 * 4, 2 * 2 * 8 * 8 * 6 * 9 * 4, 0)

    def looped(x, w):
        return jax.lax.scan(lambda h, _: (h @ w, None), x, None, length=5)[0]

    assert count_flops(looped, spec(4, 16), spec(16, 16)).total == 5 * 2 * 4 * 16 * 16


def test_depth_head_flops_without_cost_analysis(no_cost_analysis):
    """Convolutions dominate the DPT head: its count grows ~4x when the image side doubles
    (the patch grid and every feature map with it), and is far above zero."""
    small = get_config("gam-small", image_size=56)
    large = get_config("gam-small", image_size=112)
    a, b = train_flops.depth_head_flops(small), train_flops.depth_head_flops(large)
    assert a > 1e8
    assert 3.5 < b / a < 4.5


def test_gam_giant_train_flops_per_sample(no_cost_analysis):
    """The number every MFU in bench/results divides by (bench/NOTES.md): 18.19 TFLOP."""
    per_sample = train_flops.train_flops_per_sample(get_config("gam-giant"))
    assert per_sample / 1e12 == pytest.approx(18.19, abs=0.01)

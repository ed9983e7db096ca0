"""Imports TensorFlow for the host-side pipeline with the GPUs hidden from it.

TensorFlow would otherwise claim every visible GPU's memory at the first op, leaving
nothing for JAX. Every module of ``gam_jax.data`` that needs TensorFlow calls
:func:`tf` instead of importing it directly.
"""

from __future__ import annotations

from gam_jax.utils import console

_TF = None


def tf():
    """The ``tensorflow`` module, with GPUs (and TPUs) hidden from it."""
    global _TF
    if _TF is None:
        # Quiet (its C++ log, deprecation warnings) unless GAM_VERBOSE=1: set before import;
        # what its native start-up prints before its logging is set up is captured.
        console.quiet_libraries()
        with console.native_stderr_quiet():
            import tensorflow

        try:
            tensorflow.config.set_visible_devices([], "GPU")
            tensorflow.config.set_visible_devices([], "TPU")
        except (RuntimeError, ValueError):
            # Already initialised by the caller (devices can only be hidden before
            # the first op); whatever they chose stays.
            pass
        _TF = tensorflow
    return _TF


def tfds():
    """The ``tensorflow_datasets`` module (after :func:`tf` has hidden the GPUs)."""
    tf()
    import tensorflow_datasets

    return tensorflow_datasets


def graph_fn(fn):
    """``fn`` marked for tf.data without AutoGraph conversion.

    Our map functions use ``tf.cond`` / ``tf.where`` explicitly and Python control flow
    only on static values, so converting them buys nothing and costs seconds of tracing
    per map.
    """
    return tf().autograph.experimental.do_not_convert(fn)

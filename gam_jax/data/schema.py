"""The RLDS feature layout our converters and the simulator write ("sim layout").

MimicGen, RoboCasa365 and our own MJX demonstrations all become RLDS datasets with
this layout, so one registry entry standardises all three. One example is one
episode; ``steps`` holds per-step data:

* ``observation/image_external``, ``observation/image_wrist``: (S, S, 3) uint8, JPEG.
* ``observation/depth_external``, ``observation/depth_wrist``: (S, S, 1) uint16 PNG,
  millimetres (0 = invalid). Present only if ``episode_metadata/has_depth``; otherwise
  zeros (a teacher-labelling job can fill them in).
* ``observation/intrinsics_external|wrist``: (3, 3) float32, pixels of the S x S image.
* ``observation/extrinsics_external|wrist``: (4, 4) float32, camera-to-world, OpenCV
  camera axes (x right, y down, z forward).
* ``observation/proprio``: (7,) float32 [eef pos 3, eef axis-angle 3, gripper width].
* ``action``: (7,) float32 [dpos 3 (m), drot axis-angle 3 (rad, world frame), gripper
  (1 = close)], in the dataset's own units (normalisation happens in the pipeline).
* ``reward``, ``discount`` float32; ``is_first``, ``is_last``, ``is_terminal`` bool;
  ``language_instruction`` text.

``episode_metadata``: ``episode_id`` text, ``source`` text (file or URI it came from),
``task`` text, ``has_depth`` bool.
"""

from __future__ import annotations

VIEWS = ("external", "wrist")
DEPTH_SCALE = 1000.0  # stored uint16 value per metre


def features(image_size: int = 224):
    """The ``tfds.features.FeaturesDict`` of one episode in the sim layout."""
    import numpy as np

    from gam_jax.data.tf_setup import tfds

    f = tfds().features
    obs = {}
    for v in VIEWS:
        obs[f"image_{v}"] = f.Image(shape=(image_size, image_size, 3), encoding_format="jpeg")
        obs[f"depth_{v}"] = f.Image(
            shape=(image_size, image_size, 1), dtype=np.uint16, encoding_format="png"
        )
        obs[f"intrinsics_{v}"] = f.Tensor(shape=(3, 3), dtype=np.float32)
        obs[f"extrinsics_{v}"] = f.Tensor(shape=(4, 4), dtype=np.float32)
    obs["proprio"] = f.Tensor(shape=(7,), dtype=np.float32)
    step = {
        "observation": f.FeaturesDict(obs),
        "action": f.Tensor(shape=(7,), dtype=np.float32),
        "reward": f.Scalar(dtype=np.float32),
        "discount": f.Scalar(dtype=np.float32),
        "is_first": f.Scalar(dtype=np.bool_),
        "is_last": f.Scalar(dtype=np.bool_),
        "is_terminal": f.Scalar(dtype=np.bool_),
        "language_instruction": f.Text(),
    }
    meta = {
        "episode_id": f.Text(),
        "source": f.Text(),
        "task": f.Text(),
        "has_depth": f.Scalar(dtype=np.bool_),
    }
    return f.FeaturesDict({"steps": f.Dataset(step), "episode_metadata": f.FeaturesDict(meta)})

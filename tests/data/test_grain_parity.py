"""The grain backend gives the tf.data backend's samples on the same episodes.

Without random augmentation (evaluation preprocessing, or ``AugmentConfig.none``)
every sample is compared array for array, matched by (episode, current anchor); with
the paper's augmentation on, the two streams are compared in distribution.
"""

import dataclasses

import numpy as np
import pytest

from gam_jax.data import grain_pipeline, pipeline
from gam_jax.data.augment import AugmentConfig
from gam_jax.data.config import DataConfig, MixtureConfig
from gam_jax.data.grain_loader import GrainLoader
from gam_jax.data.loader import Loader
from gam_jax.data.window import WindowConfig


def _by_key(loader):
    out = {}
    for b in loader:
        m = loader.last_meta
        for i, (ep, f) in enumerate(zip(m.episode, m.frame, strict=True)):
            out[(ep, int(f))] = {k: v[i] for k, v in b.items()}
    return out


def _both(cfg: DataConfig, ar_root, **kw):
    tf_s = _by_key(Loader(pipeline.build(cfg, **kw)))
    g = dataclasses.replace(cfg, backend="grain", data_dir=str(ar_root))
    gr_s = _by_key(GrainLoader(grain_pipeline.build(g, **kw)))
    return tf_s, gr_s


def _assert_same(tf_s, gr_s):
    assert tf_s.keys() == gr_s.keys()
    differing = total = 0
    for key, x in tf_s.items():
        y = gr_s[key]
        assert x.keys() == y.keys(), key
        for k in x:
            if k == "language":
                assert x[k] == y[k], (key, k)
                continue
            assert x[k].shape == y[k].shape and x[k].dtype == y[k].dtype, (key, k)
            if k == "images":
                # Bicubic sums in another order: a value on a .5 boundary may round the
                # other way (one grey level, a few pixels in a million).
                d = np.abs(x[k].astype(np.int16) - y[k].astype(np.int16))
                assert d.max() <= 1, key
                differing += int((d > 0).sum())
                total += d.size
            elif k == "depth":
                np.testing.assert_allclose(y[k], x[k], rtol=0, atol=1e-6, err_msg=str(key))
            else:
                np.testing.assert_array_equal(y[k], x[k], err_msg=f"{key} {k}")
    assert differing <= 1e-4 * total, (differing, total)


CASES = {
    # name, image size, augmentation, window
    "bridge-none": ("bridge_dataset", AugmentConfig.none(224), WindowConfig()),
    "mimicgen-eval": ("mimicgen_fix", AugmentConfig(image_size=24), WindowConfig(H=2, C=3)),
    "mimicgen-none": ("mimicgen_fix", AugmentConfig.none(32), WindowConfig(H=2, C=3)),
    "robocasa-eval": ("robocasa365_fix", AugmentConfig(image_size=40), WindowConfig(H=3, C=4)),
}


@pytest.mark.parametrize("case", sorted(CASES))
def test_same_samples_without_augmentation(case, data_root, ar_root, stats_dir):
    name, aug, win = CASES[case]
    cfg = DataConfig(
        mixture=MixtureConfig(datasets=(name,)),
        data_dir=str(data_root),
        stats_dir=str(stats_dir),
        train=False,
        augment=aug,
        window=win,
        batch_size=3,
    )
    tf_s, gr_s = _both(cfg, ar_root)
    assert len(tf_s) > 20
    _assert_same(tf_s, gr_s)


def test_same_episodes_per_process(data_root, ar_root, stats_dir):
    cfg = DataConfig(
        mixture=MixtureConfig(datasets=("mimicgen_fix",)),
        data_dir=str(data_root),
        stats_dir=str(stats_dir),
        train=False,
        augment=AugmentConfig.none(16),
        window=WindowConfig(H=2, C=3),
        batch_size=4,
    )
    seen = []
    for p in range(3):
        tf_s, gr_s = _both(cfg, ar_root, process_index=p, process_count=3)
        _assert_same(tf_s, gr_s)
        seen.append({ep for ep, _ in gr_s})
    assert [len(s) for s in seen] == [2, 1, 1]  # 4 episodes, the remainder to process 0
    assert not (seen[0] & seen[1]) and not (seen[1] & seen[2]) and not (seen[0] & seen[2])


def test_mixture_weights_and_shares(data_root, ar_root, stats_dir):
    names = ("mimicgen_fix", "robocasa365_fix", "gam_sim_fix")
    mix = MixtureConfig(datasets=names, gam_sim_weight=0.2)
    cfg = DataConfig(mixture=mix, data_dir=str(data_root), stats_dir=str(stats_dir))
    want = [s.probability for s in pipeline.open_sources(cfg, progress=False)]
    g = dataclasses.replace(
        cfg,
        backend="grain",
        data_dir=str(ar_root),
        augment=AugmentConfig.none(8),
        window=WindowConfig(H=1, C=2),
    )
    got = grain_pipeline.open_sources(g)
    np.testing.assert_allclose([s.probability for s in got], want, rtol=1e-12)
    # Size-balanced inside a group, group weights normalised (0.18 / 0.10 / 0.20).
    np.testing.assert_allclose(want, np.array([0.18, 0.10, 0.20]) / 0.48, rtol=1e-12)
    ds = grain_pipeline.build(g, process_index=0, process_count=1).dataset
    ids = np.array([ds[i]["dataset_id"] for i in range(960)])
    shares = np.bincount(ids, minlength=3) / len(ids)
    np.testing.assert_allclose(shares, want, atol=0.01)


def _summary(samples):
    """Per-sample statistics that the augmentation moves: image brightness and spread
    of the external view, its black (rotated-out) corners, depth validity, the
    intrinsics' focal length and principal point."""
    rows = []
    for s in samples:
        img = s["images"][:, 0].astype(np.float32)  # (F, S, S, 3)
        valid = img.reshape(len(img), -1).max(1) > 0
        v = img[valid]
        rows.append(
            [
                v.mean(),
                v.std(),
                (v.max(-1) == 0).mean(),
                s["depth_mask"][:, 0].mean(),
                s["intrinsics"][:, 0, 0, 0].mean(),
                s["intrinsics"][:, 0, 0, 2].mean(),
            ]
        )
    return np.array(rows)


def test_augmented_samples_match_in_distribution(data_root, ar_root, stats_dir):
    cfg = DataConfig(
        mixture=MixtureConfig(datasets=("mimicgen_fix",)),
        data_dir=str(data_root),
        stats_dir=str(stats_dir),
        augment=AugmentConfig(image_size=32),
        window=WindowConfig(H=2, C=3),
        batch_size=16,
        shuffle_buffer=64,
        seed=3,
    )
    n = 12
    tf_l = Loader(pipeline.build(cfg))
    a = _summary(
        [{k: v[i] for k, v in b.items()} for b in (next(tf_l) for _ in range(n)) for i in range(16)]
    )
    g = dataclasses.replace(cfg, backend="grain", data_dir=str(ar_root))
    gr_l = GrainLoader(grain_pipeline.build(g, process_index=0, process_count=1))
    b = _summary(
        [
            {k: v[i] for k, v in bb.items()}
            for bb in (next(gr_l) for _ in range(n))
            for i in range(16)
        ]
    )
    # Augmentation is on in both: rotated-out corners are black, the focal length is
    # the resize's 32 / (32 * sqrt(0.9)) times the fixture's 0.9 * 32.
    assert a[:, 2].mean() > 0.001 and b[:, 2].mean() > 0.001
    np.testing.assert_allclose(b[:, 4].mean(), 0.9 * 32 / np.sqrt(0.9), rtol=0.02)
    se = np.sqrt(a.var(0) / len(a) + b.var(0) / len(b))
    gap = np.abs(a.mean(0) - b.mean(0))
    assert np.all(gap <= 4 * se + 1e-6), (a.mean(0), b.mean(0), se)
    # ... and not the un-augmented images: the brightness spread comes from the jitter.
    assert a[:, 0].std() > 3 and b[:, 0].std() > 3

"""The device backend gives the grain backend's samples, drawn on the device.

For the batch of a step, every sample is rebuilt through the grain backend's own
functions (``window_np.window`` of the episode record, then ``decode_np.decode_sample``
with the generator the device loader drew that sample's augmentation from) and compared
array for array: the crop, the bicubic / bilinear resize, the depth and its mask, the
intrinsics, the draws handed to the train step.
"""

import dataclasses

import numpy as np
import pytest

from gam_jax.data import decode_np, device_loader, window_np
from gam_jax.data.augment import AugmentConfig
from gam_jax.data.config import DataConfig, MixtureConfig
from gam_jax.data.grain_pipeline import LoadWindow
from gam_jax.data.window import WindowConfig


def _cfg(ar_root, datasets, aug, window, **kw):
    return DataConfig(
        mixture=MixtureConfig(datasets=datasets, gam_sim_weight=1.0),
        data_dir=str(ar_root),
        backend="device",
        augment=dataclasses.replace(aug, on_device=True),
        window=window,
        batch_size=6,
        seed=5,
        **kw,
    )


CASES = {
    # datasets, augmentation (on the device's split), window
    "sim-mix-resize": (
        ("mimicgen_fix", "robocasa365_fix"),
        AugmentConfig(image_size=24),
        WindowConfig(H=2, C=3),
    ),
    "sim-no-resize": (
        ("gam_sim_fix",),
        # crop side 0.75 of 32 = 24: the crop is the output, taken as it is.
        AugmentConfig(image_size=24, crop_area=0.5625, crop_wrist=True),
        WindowConfig(H=2, C=3),
    ),
    "bridge": (("bridge_dataset",), AugmentConfig(image_size=56), WindowConfig(H=2, C=4)),
}


def _reference(pipe, loader, step, i, row):
    t = pipe.table
    src = pipe.sources[int(t["dataset_id"][row])]
    traj = LoadWindow(src, pipe.cfg).trajectory(int(t["record"][row]))
    s = window_np.window(traj, int(t["frame"][row]), pipe.cfg.window)
    s["dataset_id"] = src.dataset_id
    rng = np.random.default_rng([pipe.seed, step, i])
    return decode_np.decode_sample(
        s,
        pipe.cfg,
        with_depth=pipe.with_depth,
        image_keys=tuple(src.info.image_keys),
        depth_keys=tuple(src.info.depth_keys),
        rng=rng,
    )


@pytest.mark.parametrize("case", sorted(CASES))
def test_samples_match_the_grain_backend(case, ar_root):
    datasets, aug, win = CASES[case]
    cfg = _cfg(ar_root, datasets, aug, win)
    pipe = device_loader.build(cfg, progress=False, threads=2)
    loader = device_loader.DeviceLoader(pipe)
    differing = total = compared = 0
    for step in range(3):
        rows = loader.rows(step)
        batch = next(loader)
        for i, row in enumerate(rows):
            ref = _reference(pipe, loader, step, i, row)
            for k, got in batch.items():
                got = np.asarray(got[i])
                if k == "language":
                    assert got == ref[k]
                    continue
                want = np.asarray(ref[k])
                assert got.shape == want.shape and got.dtype == want.dtype, (k, got.shape)
                if k == "images":
                    d = np.abs(got.astype(np.int16) - want.astype(np.int16))
                    assert d.max() <= 1, (case, step, i)
                    differing += int((d > 0).sum())
                    total += d.size
                elif k in ("depth", "intrinsics"):
                    np.testing.assert_allclose(got, want, rtol=1e-6, atol=1e-6, err_msg=k)
                else:
                    np.testing.assert_array_equal(got, want, err_msg=f"{case} {k}")
            compared += 1
    assert compared == 18
    assert differing <= 1e-3 * total, (differing, total)
    # The crops were random (the test compares augmented samples, not centre crops).
    assert len({tuple(loader.draws(s)[0][:, 0, 0]) for s in range(3)}) == 3


def test_depth_and_views_are_there(ar_root):
    """The mixture case above has depth (and one episode without it) and both views."""
    datasets, aug, win = CASES["sim-mix-resize"]
    pipe = device_loader.build(_cfg(ar_root, datasets, aug, win), progress=False, threads=2)
    assert pipe.with_depth
    assert all(g == (32, 32) for g in pipe.geometry)
    b = next(device_loader.DeviceLoader(pipe))
    assert np.asarray(b["depth_mask"]).any() and np.asarray(b["images"]).max() > 0
    # Frames before an episode's start (or without depth) come out as zeros.
    assert (pipe.table["image"] == -1).any() and (pipe.table["depth"] == -1).any()


def test_mixture_shares_and_exact_resume(ar_root, tmp_path):
    datasets, aug, win = CASES["sim-mix-resize"]
    cfg = _cfg(ar_root, datasets, aug, win)
    loader = device_loader.DeviceLoader(device_loader.build(cfg, progress=False, threads=2))
    ids = np.concatenate([loader.pipeline.table["dataset_id"][loader.rows(s)] for s in range(400)])
    share = np.bincount(ids, minlength=2) / ids.size
    np.testing.assert_allclose(share, loader.probs, atol=0.03)
    for _ in range(3):
        next(loader)
    loader.save(tmp_path / "data")
    want = next(loader)
    again = device_loader.DeviceLoader(device_loader.build(cfg, progress=False, threads=2))
    again.restore(tmp_path / "data")
    assert again.step == 3
    got = next(again)
    for k in want:
        np.testing.assert_array_equal(np.asarray(got[k]), np.asarray(want[k]), err_msg=k)
    other = next(device_loader.DeviceLoader(again.pipeline))  # step 0: another batch
    assert not np.array_equal(np.asarray(other["images"]), np.asarray(want["images"]))
    (tmp_path / "grain").mkdir()
    (tmp_path / "grain" / "loader.json").write_text('{"step": 1, "seed": 5, "backend": "grain"}')
    with pytest.raises(ValueError, match="'grain' loader checkpoint"):
        again.restore(tmp_path / "grain")


def test_refuses_what_it_cannot_do(ar_root):
    datasets, aug, win = CASES["sim-mix-resize"]
    cfg = _cfg(ar_root, datasets, aug, win)
    with pytest.raises(ValueError, match="on-device"):
        dataclasses.replace(cfg, augment=aug)
    with pytest.raises(ValueError, match="for training"):
        device_loader.build(dataclasses.replace(cfg, train=False), progress=False)
    with pytest.raises(ValueError, match="2 processes"):
        device_loader.build(cfg, process_count=2, progress=False)


def test_holdout_keeps_whole_episodes_out_of_training(ar_root):
    datasets, aug, win = CASES["bridge"]
    cfg = _cfg(ar_root, datasets, aug, win, holdout=0.2)
    pipe = device_loader.build(cfg, progress=False, threads=2)
    t = pipe.table
    held = device_loader.holdout_rows(t, len(pipe.sources), 0.2, pipe.seed)
    n_eps = len(np.unique(t["episode_id"]))  # 25 bridge episodes: 5 held out
    assert len(np.unique(t["episode_id"][held])) == round(0.2 * n_eps) == 5
    np.testing.assert_array_equal(held, device_loader.holdout_rows(t, 1, 0.2, pipe.seed))
    other = device_loader.holdout_rows(t, 1, 0.2, pipe.seed + 1)
    assert not np.array_equal(held, other)  # the seed draws the episodes
    train = device_loader.DeviceLoader(pipe)
    hold = train.holdout()
    tr = np.concatenate([train.rows(s) for s in range(50)])
    ho = np.concatenate([hold.rows(s) for s in range(50)])
    assert not held[tr].any() and held[ho].all()
    assert len(np.unique(t["episode_id"][ho])) == 5  # every held-out episode is drawn
    b = next(hold)
    assert {e for e in hold.last_meta.episode} <= {pipe.episodes[i] for i in t["episode_id"][held]}
    assert b["images"].shape == next(train)["images"].shape
    # Held-out batch k is the same batch every time it is asked for.
    hold.step = 0
    np.testing.assert_array_equal(np.asarray(next(hold)["images"]), np.asarray(b["images"]))
    # fixed(): training batch k on demand, the training loader's position untouched.
    fixed = train.fixed()
    fixed.step = 3
    np.testing.assert_array_equal(fixed.rows(3), train.rows(3))
    assert not held[fixed.rows(3)].any() and train.step == 1
    # Without holdout the sampling is the grain-parity one: rows of every episode.
    plain = device_loader.DeviceLoader(
        device_loader.build(dataclasses.replace(cfg, holdout=0.0), progress=False, threads=2)
    )
    assert held[np.concatenate([plain.rows(s) for s in range(50)])].any()
    with pytest.raises(ValueError, match="holdout > 0"):
        plain.holdout()
    with pytest.raises(ValueError, match="backend='device'"):
        dataclasses.replace(cfg, backend="grain")
    with pytest.raises(ValueError, match=r"\[0, 0.5\)"):
        dataclasses.replace(cfg, holdout=0.5)


def test_worker_processes_decode_what_threads_decode(ar_root):
    """``grain_workers`` > 1 decodes the episodes in spawned processes (the GIL held 16
    threads to one's speed): the same frames, states, tables and episodes as threads."""
    datasets, aug, win = CASES["sim-mix-resize"]
    cfg = _cfg(ar_root, datasets, aug, win)
    by_threads = device_loader.build(cfg, progress=False, threads=2)
    by_procs = device_loader.build(
        dataclasses.replace(cfg, grain_workers=2), progress=False, threads=2
    )
    assert by_procs.episodes == by_threads.episodes and len(by_threads.episodes) > 2
    assert by_procs.table.keys() == by_threads.table.keys()
    for k in by_threads.table:
        np.testing.assert_array_equal(by_procs.table[k], by_threads.table[k], err_msg=k)
    for a, b in zip(by_procs.frames, by_threads.frames, strict=True):
        for x, y in zip(a, b, strict=True):
            np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
    assert np.asarray(by_threads.frames[0][0]).any()


def test_a_frame_of_another_size_is_one_error_from_a_worker():
    """An episode decoded apart (a worker's) whose frames differ in size from the view's
    earlier ones: the DataError names both places, as when decoding into the stores."""

    def episode(shape, where):
        rgb = np.zeros((2, *shape), np.uint8)
        view = (rgb, np.ones(2, np.int8), None, np.zeros(2, np.int8), {"rgb": where})
        return {"stores": [view] * device_loader.V}

    stores = [device_loader._Store(4, v, False) for v in range(device_loader.V)]
    device_loader._put_episode(stores, episode((8, 8, 3), "episode 'e0' step 0"), 0)
    assert stores[1].rgb.shape == (4, 8, 8, 3) and list(stores[1].rgb_state) == [1, 1, 0, 0]
    with pytest.raises(
        device_loader.DataError,
        match=r"ep 1: view 0 rgb frame of shape \(9, 8, 3\), but episode 'e0' step 0 gave \(8",
    ):
        device_loader._put_episode(stores, episode((9, 8, 3), "ep 1"), 2)

"""tf.data pipeline: batch contract, augmentation, flip geometry, determinism/resume, caches."""
from __future__ import annotations

import dataclasses
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import tensorflow as tf

from conftest import default_image, write_image
from st_monodepth.config import DataConfig
from st_monodepth.data import kitti as K
from st_monodepth.data.kitti import RawDataset
from st_monodepth.data.pipeline import (UNKNOWN_CALIBRATION, Shard, augment_sample,
                                        calibration_indices, epoch_permutation, make_dataset,
                                        make_preprocessed_cache, resize_image)

REPO = Path(__file__).resolve().parents[1]
DATE, DRIVE = "2011_09_26", "2011_09_26_drive_0001_sync"
KEYS = {"left", "right", "intrinsics_gt", "baseline_m"}


def cfg_(**kw) -> DataConfig:
    base = dict(height=16, width=32, src_offsets=(-1, 1), augment_color=False, augment_flip=False,
                num_parallel_calls=2)
    base.update(kw)
    return DataConfig(**base)


def take(ds, n):
    return [{k: v.numpy() for k, v in b.items()} for b in ds.take(n)]


@pytest.fixture
def two_drives(make_fake_raw_root):
    fake = make_fake_raw_root(drives={(DATE, DRIVE): 6, (DATE, "2011_09_26_drive_0002_sync"): 5})
    return fake, RawDataset(fake.root, fake.entries)          # 4 + 3 = 7 samples


def test_batch_contract_and_content(two_drives):
    fake, ds = two_drives
    cfg = cfg_()
    batches = take(make_dataset(ds, cfg, 3, training=False, repeat=False), 10)
    assert [len(b["left"]) for b in batches] == [3, 3, 1]            # eval keeps the remainder
    b = batches[0]
    assert set(b) == KEYS
    assert b["left"].shape == b["right"].shape == (3, 3, 16, 32, 3)
    assert b["left"].dtype == b["right"].dtype == b["intrinsics_gt"].dtype == np.float32
    assert b["intrinsics_gt"].shape == (3, 4) and b["baseline_m"].shape == (3,)
    assert b["left"].min() >= 0 and b["left"].max() <= 1
    calib = K.load_raw_calibration(fake.root / DATE)
    np.testing.assert_allclose(b["intrinsics_gt"], np.tile(calib.intrinsics_at(32, 16), (3, 1)), rtol=1e-6)
    np.testing.assert_allclose(b["baseline_m"], 0.5327, rtol=1e-5)
    # Frame order t, t-1, t+1 and cameras: sample 0 is frame 1 of drive 0001 (area resize).
    for f, frame in enumerate((1, 0, 2)):
        for key, cam in (("left", 2), ("right", 3)):
            want = resize_image(K.read_image(fake.image(DATE, DRIVE, cam, frame)), 32, 16) / 255.0
            np.testing.assert_allclose(b[key][0, f], want, atol=1e-6)
    # Training: static batch shape and an endless stream.
    tb = take(make_dataset(ds, cfg, 4, training=True), 5)
    assert len(tb) == 5 and all(x["left"].shape == (4, 3, 16, 32, 3) for x in tb)
    one_epoch = take(make_dataset(ds, cfg, 4, training=True, repeat=False), 10)
    assert len(one_epoch) == 1                                       # 7 samples: remainder dropped


def test_per_epoch_permutation_and_seed(two_drives):
    _, ds = two_drives
    ds_ = make_dataset(ds, cfg_(), 7, training=True, seed=5, return_index=True)
    epochs = [b["index"] for b in take(ds_, 3)]
    for e, idx in enumerate(epochs):
        assert sorted(idx) == list(range(7))                         # every sample once an epoch
        np.testing.assert_array_equal(idx, epoch_permutation(7, 5, e))
    assert not all(np.array_equal(epochs[0], x) for x in epochs[1:])
    other = take(make_dataset(ds, cfg_(), 7, training=True, seed=6, return_index=True), 1)[0]["index"]
    assert not np.array_equal(other, epochs[0])
    again = take(make_dataset(ds, cfg_(), 7, training=True, seed=5, return_index=True), 3)
    assert all(np.array_equal(a["index"], b) for a, b in zip(again, epochs))


def test_resume_with_skip_batches_sees_the_same_batches(two_drives):
    _, ds = two_drives
    cfg = cfg_(augment_color=True, augment_prob=0.5, augment_flip=True)
    full = take(make_dataset(ds, cfg, 3, training=True, seed=11), 8)   # crosses epoch ends (7 samples)
    for skip in (1, 2, 5):
        resumed = take(make_dataset(ds, cfg, 3, training=True, seed=11, skip_batches=skip), 8 - skip)
        for a, b in zip(resumed, full[skip:]):
            for k in KEYS:
                np.testing.assert_array_equal(a[k], b[k])
    # Same for the unshuffled evaluation order.
    ev = take(make_dataset(ds, cfg, 2, training=False), 6)
    ev2 = take(make_dataset(ds, cfg, 2, training=False, skip_batches=4), 2)
    np.testing.assert_array_equal(ev2[0]["left"], ev[4]["left"])
    np.testing.assert_array_equal(ev2[1]["left"], ev[5]["left"])


def test_worker_shards_are_disjoint_slices_of_the_one_process_batches(two_drives):
    _, ds = two_drives
    cfg = cfg_(augment_color=True, augment_prob=0.5, augment_flip=True)
    whole = take(make_dataset(ds, cfg, 4, training=True, seed=3, return_index=True, skip_batches=1), 7)
    # 2 workers x 1 replica, and 1 worker of 2 with 2 local replicas (batches served in turn).
    for count, replicas in ((2, 1), (2, 2)):
        per = 4 // (count * replicas)
        shards = [take(make_dataset(ds, cfg, 4, training=True, seed=3, return_index=True,
                                    skip_batches=1, shard=Shard(count, w, replicas)), 7 * replicas)
                  for w in range(count)]
        for b, want in enumerate(whole):
            parts = [x for s in shards for x in s[b * replicas:(b + 1) * replicas]]
            assert all(len(x["index"]) == per for x in parts)
            for k in KEYS | {"index", "position"}:
                np.testing.assert_array_equal(np.concatenate([x[k] for x in parts]), want[k])
    # Positions 4..32 span four epochs of 7 samples: every position is read by one worker only,
    # and each epoch's 7 positions cover every sample once across the workers.
    halves = [take(make_dataset(ds, cfg, 4, training=True, seed=3, return_index=True,
                                skip_batches=1, shard=Shard(2, w, 1)), 7) for w in range(2)]
    seen = {int(p): (w, int(i)) for w, h in enumerate(halves) for x in h
            for p, i in zip(x["position"], x["index"])}
    assert sorted(seen) == list(range(4, 32))
    for e in range(1, 4):
        assert sorted(seen[p][1] for p in range(7 * e, 7 * e + 7)) == list(range(7))
    assert {w for w, _ in seen.values()} == {0, 1}
    with pytest.raises(ValueError, match="batch_size=4 does not split into 3 worker"):
        make_dataset(ds, cfg, 4, shard=Shard(3, 0, 1))
    with pytest.raises(ValueError, match="whole global batches"):
        make_dataset(ds, cfg, 4, training=False, repeat=False, shard=Shard(2, 0, 1))


def _fit_colour(x, y):
    """Fit y = x**g * a_c per channel on unclipped pixels; returns (g, a_r, a_g, a_b)."""
    ok = (x > 0.05) & (y < 0.999)
    rows, rhs = [], []
    for c in range(3):
        m = ok[..., c]
        lx = np.log(x[..., c][m])
        onehot = np.zeros((len(lx), 3))
        onehot[:, c] = 1
        rows.append(np.concatenate([lx[:, None], onehot], 1))
        rhs.append(np.log(y[..., c][m]))
    sol, *_ = np.linalg.lstsq(np.concatenate(rows), np.concatenate(rhs), rcond=None)
    return np.array([sol[0], *np.exp(sol[1:])])


def test_colour_augmentation_is_identical_for_all_views(two_drives):
    _, ds = two_drives
    plain = take(make_dataset(ds, cfg_(), 7, training=True, seed=2), 2)
    aug = take(make_dataset(ds, cfg_(augment_color=True, augment_prob=1.0), 7, training=True, seed=2), 2)
    lo = np.array([0.8, 0.5 * 0.8, 0.5 * 0.8, 0.5 * 0.8])
    hi = np.array([1.2, 2.0 * 1.2, 2.0 * 1.2, 2.0 * 1.2])
    params = []
    for p, a in zip(plain, aug):
        assert a["left"].min() >= 0 and a["left"].max() <= 1
        for i in range(7):
            views = [(p[k][i, f], a[k][i, f]) for k in ("left", "right") for f in range(3)]
            fits = np.array([_fit_colour(x, y) for x, y in views])
            np.testing.assert_allclose(fits, np.tile(fits[0], (6, 1)), rtol=2e-3)   # one transform
            assert np.all(fits[0] > lo - 1e-3) and np.all(fits[0] < hi + 1e-3)
            params.append(fits[0])
        np.testing.assert_array_equal(a["intrinsics_gt"], p["intrinsics_gt"])
    assert np.std(np.array(params)[:, 0]) > 0.02            # different samples, different gamma
    # The pipeline's table lookup equals the pure-TF augment_sample for the same seed.
    cfg = cfg_(augment_color=True, augment_prob=0.7, augment_flip=True)
    tr = take(make_dataset(ds, cfg, 7, training=True, seed=9, return_index=True), 2)
    ev = take(make_dataset(ds, cfg_(), 7, training=False), 1)[0]
    for b in tr:
        for j, (i, pos) in enumerate(zip(b["index"], b["position"])):
            l, r, k = augment_sample(tf.constant(ev["left"][i]), tf.constant(ev["right"][i]),
                                     tf.constant(ev["intrinsics_gt"][i]), cfg,
                                     tf.constant([9, pos], tf.int64))
            np.testing.assert_allclose(b["left"][j], l.numpy(), atol=2e-6)
            np.testing.assert_allclose(b["right"][j], r.numpy(), atol=2e-6)
            np.testing.assert_allclose(b["intrinsics_gt"][j], k.numpy(), rtol=1e-6)
    # augment_prob=0 changes nothing; evaluation never augments.
    none = take(make_dataset(ds, cfg_(augment_color=True, augment_prob=0.0), 7, training=True, seed=2), 1)
    np.testing.assert_array_equal(none[0]["left"], plain[0]["left"])
    ev = take(make_dataset(ds, cfg_(augment_color=True, augment_prob=1.0, augment_flip=True), 7,
                           training=False), 1)
    ev0 = take(make_dataset(ds, cfg_(), 7, training=False), 1)
    np.testing.assert_array_equal(ev[0]["left"], ev0[0]["left"])


W, H = 48, 16


def _disp_right(x):
    """Known D^r of the synthetic pair, in pixels: R(x) = L(x + D^r(x))."""
    return np.where(x < W // 2, 2, 5)


def _stereo_image(date, drive, camera, frame, width, height):
    left = default_image(date, drive, 2, frame, width, height)
    if camera == 2:
        return left
    x = np.arange(width)
    src = np.minimum(x + _disp_right(x), width - 1)
    return left[:, src]


def test_flip_swaps_cameras_and_keeps_geometry(make_fake_raw_root):
    fake = make_fake_raw_root(drives={(DATE, DRIVE): 10}, width=W, height=H, image_fn=_stereo_image)
    ds = RawDataset(fake.root, fake.entries)
    cfg = cfg_(height=H, width=W, augment_flip=True)                 # identity resize: exact pixels
    flipped = take(make_dataset(ds, cfg, 8, training=True, seed=4, return_index=True), 3)
    orig = take(make_dataset(ds, cfg_(height=H, width=W), 8, training=False, return_index=True), 1)[0]
    x = np.arange(W)
    n_flip = n_plain = 0
    for b in flipped:
        for j, i in enumerate(b["index"]):
            k0 = orig["intrinsics_gt"][i]
            if b["intrinsics_gt"][j, 2] == k0[2]:
                n_plain += 1
                np.testing.assert_array_equal(b["left"][j], orig["left"][i])
                continue
            n_flip += 1
            np.testing.assert_allclose(b["intrinsics_gt"][j], [k0[0], k0[1], W - 1 - k0[2], k0[3]], rtol=1e-6)
            # Every frame: new left = mirrored right camera, new right = mirrored left camera,
            # so temporal neighbours stay with one physical camera.
            np.testing.assert_array_equal(b["left"][j], orig["right"][i][:, :, ::-1])
            np.testing.assert_array_equal(b["right"][j], orig["left"][i][:, :, ::-1])
            # Geometry: the flipped pair's D^l is the mirrored D^r (positive), i.e.
            # L'(x) = R'(x - D^r(W-1-x)) wherever the original pair defines it.
            d = _disp_right(W - 1 - x)
            ok = x >= d
            for f in range(3):
                lf, rf = b["left"][j, f], b["right"][j, f]
                np.testing.assert_array_equal(lf[:, x[ok]], rf[:, (x - d)[ok]])
                # ... and not the mirrored D^l: the right half would disagree.
                assert not np.array_equal(lf[:, x[ok]], rf[:, (x - d[::-1])[ok]])
    assert n_flip > 3 and n_plain > 3


def test_caches_give_identical_batches(two_drives, tmp_path):
    fake, ds = two_drives
    ref = take(make_dataset(ds, cfg_(), 7, training=False, repeat=False), 1)[0]
    mem = take(make_dataset(ds, cfg_(cache="memory"), 7, training=False), 2)
    cache_dir = tmp_path / "cache"
    disk = take(make_dataset(ds, cfg_(cache=str(cache_dir)), 7, training=False), 2)
    for b in mem + disk:
        for k in KEYS:
            np.testing.assert_array_equal(b[k], ref[k])
    files = make_preprocessed_cache(ds, cfg_(), cache_dir)
    assert len(files) == 2 * 11 and all(p.stat().st_size == 16 * 32 * 3 for p in files.values())
    manifest = json.loads((cache_dir / "16x32" / "manifest.json").read_text())
    assert manifest["height"] == 16 and len(manifest["images"]) == 22
    # Incremental: nothing re-encoded unless a source changes.
    before = {p: q.stat().st_mtime_ns for p, q in files.items()}
    make_preprocessed_cache(ds, cfg_(), cache_dir)
    assert {p: q.stat().st_mtime_ns for p, q in files.items()} == before
    src = fake.image(DATE, DRIVE, 2, 1)
    write_image(src, np.zeros((16, 48, 3), np.uint8))
    make_preprocessed_cache(ds, cfg_(), cache_dir)
    assert not np.fromfile(files[src], np.uint8).any()
    # A second resolution lives beside the first.
    make_preprocessed_cache(ds, cfg_(height=8, width=16), cache_dir)
    assert (cache_dir / "8x16" / "manifest.json").exists()
    # Training from the cache augments per epoch like the PNG path.
    aug = cfg_(augment_color=True, augment_prob=1.0)
    a = take(make_dataset(ds, aug, 7, seed=1), 1)[0]
    write_image(src, K.read_image(fake.image(DATE, DRIVE, 2, 0)))       # undo, re-cache
    b = take(make_dataset(ds, dataclasses.replace(aug, cache=str(cache_dir)), 7, seed=1), 1)[0]
    c = take(make_dataset(ds, aug, 7, seed=1), 1)[0]
    np.testing.assert_allclose(b["left"], c["left"], atol=1e-6)
    assert a["left"].shape == b["left"].shape


def test_calibration_index_follows_the_drive_date(make_fake_raw_root):
    """model.intrinsics_head=per_sequence: each sample's position in calibration_dates (its
    split line's date), -1 for a date not listed; no such key without a list."""
    other = "2011_09_30"
    fake = make_fake_raw_root(drives={(DATE, DRIVE): 4, (other, f"{other}_drive_0016_sync"): 4})
    ds = RawDataset(fake.root, fake.entries)                   # 2 + 2 samples, in split order
    assert [s.entry.date for s in ds.samples] == [DATE, DATE, other, other]
    np.testing.assert_array_equal(calibration_indices(ds, (other, DATE)), [1, 1, 0, 0])
    np.testing.assert_array_equal(calibration_indices(ds, (other,)),
                                  [UNKNOWN_CALIBRATION] * 2 + [0, 0])
    batch = take(make_dataset(ds, cfg_(), 4, training=False, repeat=False,
                              calibration_dates=(other, DATE)), 1)[0]
    assert set(batch) == KEYS | {"calibration_index"}
    assert batch["calibration_index"].dtype == np.int32
    np.testing.assert_array_equal(batch["calibration_index"], [1, 1, 0, 0])
    # Training order is shuffled; the index travels with its sample.
    seen = take(make_dataset(ds, cfg_(), 4, training=True, return_index=True,
                             calibration_dates=(other, DATE)), 3)
    for b in seen:
        np.testing.assert_array_equal(b["calibration_index"], np.where(b["index"] < 2, 1, 0))
    assert set(take(make_dataset(ds, cfg_(), 4, training=False), 1)[0]) == KEYS


def test_pipeline_errors(two_drives, make_fake_raw_root):
    fake, ds = two_drives
    with pytest.raises(ValueError, match="src_offsets"):
        make_dataset(ds, cfg_(src_offsets=(-1,)), 2)
    bad = fake.image(DATE, DRIVE, 3, 2)
    bad.write_bytes(bad.read_bytes()[:100])
    # Without skipping, iterating fails with the reader's error naming the file.
    with pytest.raises(tf.errors.OpError, match=r"image_03.data.0000000002\.png: truncated PNG"):
        take(make_dataset(ds, cfg_(), 7, training=False), 1)
    # With skip_unreadable the dataset is validated first: bad samples removed and counted.
    ds2 = RawDataset(fake.root, fake.entries, skip_unreadable=True)
    out = take(make_dataset(ds2, cfg_(skip_unreadable=True), 1, training=False, repeat=False), 10)
    assert len(out) == 7 - 3 and ds2.stats["skipped"] == {"unreadable": 3}
    empty = make_fake_raw_root(name="empty", drives={(DATE, DRIVE): 2})
    with pytest.raises(ValueError, match="no usable samples"):
        make_dataset(RawDataset(empty.root, empty.entries), cfg_(), 2)


@pytest.mark.slow   # 13-58 s here: make test stays within 8 min; make test-all runs it
def test_bench_data_tool_runs(two_drives, tmp_path):
    fake, _ = two_drives
    split = fake.write_split()
    out = subprocess.run(
        [sys.executable, str(REPO / "tools" / "bench_data.py"), "--data", str(fake.root), "--split",
         str(split), "--height", "16", "--width", "32", "--batch", "2", "--batches", "3",
         "--cache", str(tmp_path / "c"), "--json"],
        capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr[-2000:]
    report = json.loads(out.stdout)
    assert report["png"]["samples_per_s"] > 0 and report["cached"]["samples_per_s"] > 0
    assert report["num_samples"] == 7

# The shared part of code_yaw_decoding.py, initial_code_size.py, motion_signal.py and
# ../narrow_steps/fx_profile.py: (t, t-1) pairs of a synthetic camera's training split, with
# their ground truth, the FC groups' input (both frames' codes) for them, and the per-pair
# temporal loss the last two scan.
import json
import cv2
import numpy as np
import tensorflow as tf
from pathlib import Path

from st_monodepth import evaluation, geometry, losses
from st_monodepth.data import kitti


def random_training_pairs(root: Path, n: int) -> list:
    """``n`` samples of ``root``'s training split, drawn without replacement (seed 0)."""
    dataset = kitti.RawDataset(root / "raw", kitti.read_split(root / "splits" / "train_files.txt"),
                               src_offsets=(-1,))
    rng = np.random.default_rng(0)
    return [dataset.samples[i] for i in rng.choice(len(dataset.samples), n, replace=False)]


def fc_input(model, samples, height: int, width: int) -> tf.Tensor:
    """``[len(samples), D]``: what the FC groups read for each pair (t, t-1), at the model's
    input size."""
    load = lambda p: tf.image.resize(kitti.read_image(p)[None].astype(np.float32) / 255.,
                                     (height, width))
    frames = [tf.concat([load(s.left[j]) for s in samples], 0) for j in (0, 1)]
    return model.pair_features(
        [model._frame_code(model.encoder.encode(x, with_masks=False)[0]) for x in frames])


def strided_pairs(root: Path, height: int, width: int, drives: int = 3) -> dict:
    """Every 5th (t, t-1) pair (t = 5 ... 140) of the first ``drives`` drives of ``root/gt``
    (training drives of the generator's layout), resized to ``height x width``: 28 pairs per
    drive. Returns ``target``, ``source`` ``[N, h, w, 3]`` in [0, 1]; ``depth`` ``[N, h, w]``
    ground truth in metres (200 where the renderer left none); ``axis_angle`` (rad) and
    ``translation`` (m) ``[N, 3]`` of ``T_src_to_t``; ``K`` (fx, fy, x0, y0) in pixels of
    the resized image (``x * size ratio``, as motion_signal.py was measured with); and
    ``baseline_m``."""
    meta = json.load(open(root / "meta.json"))["config"]
    to_work = np.array([width / meta["width"], height / meta["height"]] * 2, np.float32)
    K = np.array([meta["fx"], meta["fy"], meta["cx"], meta["cy"]], np.float32) * to_work
    out = {k: [] for k in ("target", "source", "depth", "relative")}
    for drive in sorted(p.name for p in (root / "gt").iterdir())[:drives]:
        poses = evaluation.relative_poses_from_absolute(
            kitti.read_poses(root / "gt" / drive / "poses.txt"))
        images = sorted((root / "raw").glob(f"*/{drive}/image_02/data"))[0]
        read = lambda f: cv2.resize(kitti.read_image(images / f"{f:010d}.png"), (width, height),
                                    interpolation=cv2.INTER_AREA).astype(np.float32) / 255.
        for k in range(5, 145, 5):
            out["target"].append(read(k))
            out["source"].append(read(k - 1))
            out["relative"].append(poses[k - 1])
            d = cv2.imread(str(root / "gt" / drive / "depth" / f"{k:010d}.png"), -1) / 256.
            d = cv2.resize(d.astype(np.float32), (width, height),
                           interpolation=cv2.INTER_NEAREST)
            out["depth"].append(np.where(d > 0, d, 200.0))
    out = {k: np.stack(v) for k, v in out.items()}
    rel = out.pop("relative")
    out["axis_angle"] = np.array([cv2.Rodrigues(r[:3, :3])[0][:, 0] for r in rel], np.float32)
    out["translation"] = rel[:, :3, 3].astype(np.float32)
    out["depth"] = out["depth"].astype(np.float32)
    out["K"], out["baseline_m"] = K, float(meta["baseline"])
    return out


def true_disparities(depth, K, baseline_m: float, num_scales: int) -> list:
    """Per loss scale ``[N, h, w]``: the disparity (fraction of width) that ground-truth
    ``depth [N, H, W]`` (m) has at focal length ``K[0]`` (pixels of level 0), depth resized
    by nearest neighbour as the loss pyramid halves the images."""
    n, H, W = depth.shape
    out = []
    for s in range(num_scales):
        h, w = H >> s, W >> s
        fx = geometry.scale_intrinsics(tf.constant(np.tile(K, (n, 1))), w / W, h / H)[:, 0]
        out.append(geometry.depth_to_disparity(
            tf.image.resize(depth[..., None], (h, w), method="nearest")[..., 0], fx,
            np.full(n, baseline_m, np.float32), w))
    return out


def temporal_loss_per_pair(tgt, src, disps, rotation, translation, K, baseline):
    """``[N]``: the temporal term summed over the scales, each averaged over a pair's valid
    pixels (as the training loss averages it over the batch's). ``tgt``, ``src``: image
    pyramids, level 0 the working size; ``disps``: per level ``[N, h, w]`` (fraction of
    width); ``K`` ``[N, 4]`` pixels of level 0; ``baseline`` ``[N]`` (m)."""
    H, W = tgt[0].shape[1:3]
    total = 0.0
    for t, s, d in zip(tgt, src, disps):
        h, w = t.shape[1:3]
        intr = geometry.scale_intrinsics(K, w / W, h / H)
        error, valid = losses.temporal_error_map(t, s, d, rotation, translation, intr, baseline)
        v = tf.cast(valid, error.dtype)
        total += tf.reduce_sum(error * v, [1, 2]) / tf.maximum(tf.reduce_sum(v, [1, 2]), 1.0)
    return total

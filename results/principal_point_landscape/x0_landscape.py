#!/usr/bin/env python3
"""How well does the temporal loss itself pin the principal point x0? (issue 9, x0 within 3 %)

For (t, t-1) pairs of the training drives of a synthetic dataset, at the cpu preset's 256x64,
the temporal photometric error (the loss's SSIM + L1, eq. 1/4/5, valid-pixel mean) is
evaluated with x0 shifted by a range of offsets from the truth, everything else true:

  --mode conditional  depth and pose held fixed (only x0 moves);
  --mode profile      every pair's 6-DoF pose re-fitted (Adam, 120 iterations from the truth)
                      for each offset, as the pose head is free to do in training.

Depth is the ground truth (GT z) or, with --run, the trained network's (z = B fx / d with
the true fx, so that only the shape of its depth enters). The minimum of a curve is where the
loss puts x0 given that depth; its depth (how much the loss rises per px) is how strongly.

    python results/principal_point_landscape/x0_landscape.py --data DATASET --mode profile \
        [--run RUN] --out FILE.json
"""
from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import cv2
import numpy as np
import tensorflow as tf

from st_monodepth import geometry, losses
from st_monodepth.data import kitti
from st_monodepth.data.kitti.calibration import load_raw_calibration
from st_monodepth.data.pipeline import resize_image
from st_monodepth.data.synthetic import DEPTH_PNG_SCALE

WIDTH, HEIGHT = 256, 64


def load_pairs(root: Path, stride: int):
    """Targets, sources, GT depth, GT T_t_to_src and GT intrinsics at WIDTH x HEIGHT."""
    entries = kitti.read_split(root / "splits" / "train_files.txt")
    tgt, src, depth, poses, intr = [], [], [], [], []
    for date, drive in sorted({(e.date, e.drive) for e in entries}):
        calib = load_raw_calibration(root / "raw" / date)
        w0, h0 = (int(v) for v in calib.image_size)
        k = w0 // WIDTH              # the generator's size is an integer multiple
        P = kitti.read_poses(root / "gt" / drive / "poses.txt")     # camera 2 -> frame 0
        K = calib.intrinsics_at(WIDTH, HEIGHT)

        def image(i):
            raw = kitti.read_image(kitti.image_path(root / "raw", date, drive, 2, i))
            return resize_image(raw, WIDTH, HEIGHT)

        for t in range(1, len(P), stride):
            d = cv2.imread(str(root / "gt" / drive / "depth" / f"{t:010d}.png"),
                           cv2.IMREAD_UNCHANGED).astype(np.float32) / DEPTH_PNG_SCALE
            # k x k block mean (the block's pixel centres average to the new centre); a block
            # with any pixel missing is left out
            b = d.reshape(HEIGHT, k, WIDTH, k)
            full = (b > 0).all(axis=(1, 3))
            tgt.append(image(t))
            src.append(image(t - 1))
            depth.append(np.where(full, b.mean(axis=(1, 3)), 0.0))
            poses.append(np.linalg.inv(P[t - 1]) @ P[t])
            intr.append(K)
    return (np.stack(tgt), np.stack(src), np.stack(depth).astype(np.float32),
            np.stack(poses).astype(np.float32), np.stack(intr).astype(np.float32),
            calib.baseline_m)


def learned_depth(run: str, images_u8: np.ndarray, fx: np.ndarray, baseline_m: float):
    from st_monodepth.export import load_predictor
    module, meta = load_predictor(run=run)
    disp = np.concatenate([module.depth(tf.constant(images_u8[i:i + 16]))["disparity"].numpy()
                           for i in range(0, len(images_u8), 16)])
    return (baseline_m * fx[:, None, None] / np.maximum(disp, 1e-3)).astype(np.float32), meta


def error_fn(tgt, src, depth, mask, intr):
    """Mean over pairs of the valid-pixel mean photometric error, for poses (r, t)."""
    intr = tf.constant(intr)

    @tf.function
    def f(rotation, translation):
        T = geometry.pose_vec_to_matrix(rotation, translation)
        coords, valid = geometry.inverse_warp_coords(depth, T, intr)
        warped, _ = geometry.bilinear_sample(src, coords)
        err = losses.photometric_error(tgt, warped)
        m = valid * mask
        return tf.reduce_mean(tf.reduce_sum(err * m, [1, 2]) / tf.reduce_sum(m, [1, 2]))
    return f


def refit(f, r0, t0, iters: int):
    """Adam on every pair's pose (steps of 1e-4 rad and 2e-3 m, x0.3 for the second half)."""
    r, t = tf.Variable(r0), tf.Variable(t0)
    moments = [(np.zeros_like(a), np.zeros_like(a)) for a in (r0, t0)]

    @tf.function
    def grads():
        with tf.GradientTape() as tape:
            loss = f(r, t)
        return tape.gradient(loss, [r, t])
    for i in range(1, iters + 1):
        decay = 1.0 if i <= iters // 2 else 0.3
        for var, g, (m, v), lr in zip((r, t), grads(), moments, (1e-4, 2e-3)):
            g = g.numpy()
            m[:] = 0.9 * m + 0.1 * g
            v[:] = 0.999 * v + 0.001 * g * g
            var.assign_sub(lr * decay * (m / (1 - 0.9 ** i)) / (np.sqrt(v / (1 - 0.999 ** i)) + 1e-12))
    return float(f(r, t))


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--data", required=True, help="synthetic dataset root (with gt/)")
    p.add_argument("--run", help="training run whose depth to use (default: GT depth)")
    p.add_argument("--mode", choices=("conditional", "profile"), required=True)
    p.add_argument("--stride", type=int, default=12, help="every stride-th frame as a target")
    p.add_argument("--offsets", default="-6:9:1.5", help="x0 offsets in px, start:stop:step")
    p.add_argument("--iters", type=int, default=120)
    p.add_argument("--out", required=True)
    args = p.parse_args(argv)
    t_start = time.perf_counter()
    tgt_u8, src_u8, gt_depth, T, intr, baseline = load_pairs(Path(args.data), args.stride)
    have_gt = (gt_depth > 0).astype(np.float32)
    out = {"data": args.data, "mode": args.mode, "pairs": len(T), "size": [WIDTH, HEIGHT],
           "x0_true_px": float(intr[0, 2]), "depth": "ground truth"}
    if args.run:
        depth, meta = learned_depth(args.run, tgt_u8, intr[:, 0], baseline)
        log_ratio = np.where(have_gt > 0, np.log(np.maximum(depth, 1e-3) / np.maximum(gt_depth, 1e-3)), np.nan)
        out.update(depth=f"learned ({args.run})", learned_intrinsics=meta.get("intrinsics_train"),
                   depth_log_error_by_column_block_of_32=[
                       float(np.nanmean(log_ratio[..., i:i + 32])) for i in range(0, WIDTH, 32)],
                   depth_log_error_by_row_block_of_8=[
                       float(np.nanmean(log_ratio[:, i:i + 8])) for i in range(0, HEIGHT, 8)])
        mask = np.ones_like(have_gt)
    else:
        depth, mask = np.where(have_gt > 0, gt_depth, 50.0), have_gt
    f_args = [tf.constant(a) for a in (tgt_u8.astype(np.float32) / 255.0,
                                       src_u8.astype(np.float32) / 255.0,
                                       np.clip(depth, 0.1, 200.0), mask)]
    r0 = geometry.matrix_to_axis_angle(tf.constant(T[:, :3, :3])).numpy()
    t0 = T[:, :3, 3].copy()
    start, stop, step = (float(v) for v in args.offsets.split(":"))
    offsets = np.arange(start, stop + 1e-6, step)
    errors = []
    for dx in offsets:
        k = intr.copy()
        k[:, 2] += dx
        f = error_fn(*f_args, k)
        errors.append(refit(f, r0, t0, args.iters) if args.mode == "profile" else float(f(r0, t0)))
        print(f"x0 {dx:+.1f} px: error {errors[-1]:.5f}", flush=True)
    errors = np.array(errors)
    i = int(np.argmin(errors))
    best = float(offsets[i])
    if 0 < i < len(errors) - 1:      # vertex of the parabola through the three around it
        a, b, c = errors[i - 1:i + 2]
        best += step * 0.5 * (a - c) / (a - 2 * b + c)
    out.update(offsets_px=offsets.tolist(), error=errors.tolist(), argmin_offset_px=best,
               wall_s=time.perf_counter() - t_start)
    print(f"argmin: x0 {best:+.2f} px from the truth ({out['x0_true_px']:.2f} px)")
    Path(args.out).write_text(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()

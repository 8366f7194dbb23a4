"""Does the temporal loss itself pin the step length? For (t, t-1) pairs of a synthetic
dataset's training drives at the cpu preset's 256x64 (every 12th frame), the temporal
photometric error (SSIM + L1, the valid-pixel mean, then the mean over pairs) with every
pair's true translation scaled by a factor, and, for comparison, with its true yaw moved by a
few mrad. Everything else is true. The depth is the ground truth, or with a run the trained
network's (z = B fx / d with the true fx).

    python results/speed_variation/step_length_landscape.py DATASET [RUN] > FILE.json

It uses the loading and the error of ``results/principal_point_landscape/x0_landscape.py``.
"""
import json
import sys
from pathlib import Path

import numpy as np
import tensorflow as tf

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "principal_point_landscape"))
from x0_landscape import error_fn, learned_depth, load_pairs  # noqa: E402

from st_monodepth import geometry  # noqa: E402

SCALES = (0.6, 0.8, 0.9, 1.0, 1.1, 1.2, 1.4)
YAW_OFFSETS_RAD = (-6e-3, -3e-3, 0.0, 3e-3, 6e-3)


def main(root: str, run: str | None) -> None:
    tgt, src, gt_depth, T, intr, baseline = load_pairs(Path(root), 12)
    have = (gt_depth > 0).astype(np.float32)
    if run:
        depth, _ = learned_depth(run, tgt, intr[:, 0], baseline)
        mask = np.ones_like(have)
    else:
        depth, mask = np.where(have > 0, gt_depth, 50.0), have
    f = error_fn(tf.constant(tgt.astype(np.float32) / 255), tf.constant(src.astype(np.float32) / 255),
                 tf.constant(np.clip(depth, 0.1, 200).astype(np.float32)), tf.constant(mask), intr)
    r0 = geometry.matrix_to_axis_angle(tf.constant(T[:, :3, :3])).numpy()
    t0 = T[:, :3, 3].copy()

    def yawed(dy):
        r = r0.copy()
        r[:, 1] += dy
        return r
    print(json.dumps({
        "data": root, "depth": f"learned ({run})" if run else "ground truth", "pairs": len(T),
        "mean_step_m": float(np.linalg.norm(t0, axis=1).mean()),
        "error_by_translation_scale": {str(s): float(f(r0, t0 * s)) for s in SCALES},
        "error_by_yaw_offset_mrad": {f"{1e3 * d:+.0f}": float(f(yawed(d), t0))
                                     for d in YAW_OFFSETS_RAD}}, indent=1))


if __name__ == "__main__":
    main(sys.argv[1], sys.argv[2] if len(sys.argv) > 2 else None)

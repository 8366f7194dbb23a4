"""Which encoder level carries the step length? Kernel ridge regressions (linear kernel) from
the frozen encoder's block outputs of both frames, [f_t, f_t - f_t'], flattened, to the true
step length (m): fitted on the pairs (t, t-1) of the dataset's training drives, scored (R^2)
on its test drives. The combined arch's pose head reads the last block.

    python results/speed_variation/encoder_level_probe.py RUN_DIR DATASET > FILE.json
"""
import json
import sys
from pathlib import Path

import keras
import numpy as np
import tensorflow as tf

from st_monodepth.training.runs import load_trained_model

sys.path.insert(0, str(Path(__file__).resolve().parent))
from feature_probe import drives  # noqa: E402

RIDGE = (1e-2, 1e-1, 1e0, 1e1, 1e2)
BATCH = 32


def level_features(net, root: Path, split: str, height: int, width: int, levels):
    depth_net = net.depth_net
    blocks = keras.Model(depth_net.inputs,
                         [depth_net.get_layer(f"block{k}_relu").output for k in levels])
    feats, true = {k: [] for k in levels}, []
    for frames, steps in drives(root, split, height, width):
        per_frame = {k: [] for k in levels}
        for i in range(0, len(frames), BATCH):
            for k, out in zip(levels, blocks(tf.constant(frames[i:i + BATCH]))):
                per_frame[k].append(out.numpy().reshape(len(out), -1))
        for k in levels:
            f = np.concatenate(per_frame[k])
            feats[k].append(np.concatenate([f[1:], f[1:] - f[:-1]], axis=1))
        true.append(steps)
    return {k: np.concatenate(v) for k, v in feats.items()}, np.concatenate(true)


def kernel_ridge_r2(a, b, a_test, b_test, lam) -> float:
    mu, sd = a.mean(0), a.std(0) + 1e-6
    a, a_test = (a - mu) / sd, (a_test - mu) / sd
    scale = a.shape[1]                      # the kernel's size grows with the dimension
    alpha = np.linalg.solve(a @ a.T / scale + lam * np.eye(len(a)), b - b.mean())
    pred = (a_test @ a.T / scale) @ alpha + b.mean()
    return float(1.0 - np.mean((pred - b_test) ** 2) / np.var(b_test))


def main(run: str, root: str) -> None:
    net, cfg, _ = load_trained_model(run)
    levels = tuple(range(2, cfg.model.num_blocks + 1))
    h, w = cfg.data.height, cfg.data.width
    train, y = level_features(net, Path(root), "train_files.txt", h, w, levels)
    test, y_test = level_features(net, Path(root), "test_files.txt", h, w, levels)
    print(json.dumps({
        "run": run, "data": root, "train_pairs": len(y), "test_pairs": len(y_test),
        "r2_test": {f"block{k}": {"dims": int(train[k].shape[1]),
                                  **{f"{lam:g}": kernel_ridge_r2(train[k], y, test[k], y_test, lam)
                                     for lam in RIDGE}} for k in levels}}, indent=1))


if __name__ == "__main__":
    main(sys.argv[1], sys.argv[2])

"""Is the step length in what the combined arch's pose head reads? Ridge regressions from
frozen features of a trained run to the true step length (m): fitted on the pairs (t, t-1) of
the dataset's training drives, scored (R^2) on its test drives.

    python results/speed_variation/feature_probe.py RUN_DIR DATASET > FILE.json

The features: the pair features the three FC groups read (``motion_features``) and the
translation group's last hidden layer; beside them the network's own |t|.
"""
import json
import sys
from pathlib import Path

import keras
import numpy as np
import tensorflow as tf

from st_monodepth.data import kitti
from st_monodepth.data.pipeline import resize_image
from st_monodepth.evaluation.trajectory import relative_poses_from_absolute
from st_monodepth.training.runs import load_trained_model

RIDGE = (1e1, 1e2, 1e3, 1e4)
BATCH = 32


def features(net, height, width):
    motion = net.motion_net
    pair = keras.Model(motion.inputs, motion.get_layer("motion_features").output)
    x = inp = keras.Input((pair.output.shape[-1],))
    for layer in net.translation_head.hidden:
        x = layer(x)
    return motion, pair, keras.Model(inp, x)


def drives(root: Path, split: str, height: int, width: int):
    """Per drive of ``split``: its left frames at ``width`` x ``height`` (float 0..1,
    ``[F, h, w, 3]``) and the true length of each step t-1 -> t (m, ``[F - 1]``)."""
    entries = kitti.read_split(root / "splits" / split)
    for date, drive in sorted({(e.date, e.drive) for e in entries}):
        poses = kitti.read_poses(root / "gt" / drive / "poses.txt")
        frames = np.stack([resize_image(kitti.read_image(
            kitti.image_path(root / "raw", date, drive, 2, i)), width, height)
            for i in range(len(poses))]).astype(np.float32) / 255.0
        rel = relative_poses_from_absolute(poses, "cur_to_prev")
        yield frames, np.linalg.norm(rel[:, :3, 3], axis=1)


def pairs(nets, root: Path, split: str, height: int, width: int):
    motion, pair, hidden = nets
    out = {"pair": [], "hidden": [], "own": [], "true": []}
    for frames, steps in drives(root, split, height, width):
        for i in range(0, len(frames) - 1, BATCH):
            cur = tf.constant(frames[i + 1:i + 1 + BATCH])
            prev = tf.constant(frames[i:i + len(cur)])
            f = pair([cur, prev]).numpy()
            out["pair"].append(f)
            out["hidden"].append(hidden(f).numpy())
            out["own"].append(np.linalg.norm(motion([cur, prev])["translation"].numpy(), axis=1))
        out["true"].append(steps)
    return {k: np.concatenate(v) for k, v in out.items()}


def ridge_r2(a, b, a_test, b_test, lam) -> float:
    mu, sd = a.mean(0), a.std(0) + 1e-6
    a, a_test = (a - mu) / sd, (a_test - mu) / sd
    w = np.linalg.solve(a.T @ a + lam * np.eye(a.shape[1]), a.T @ (b - b.mean()))
    return _r2(a_test @ w + b.mean(), b_test)


def _r2(pred, true) -> float:
    return float(1.0 - np.mean((pred - true) ** 2) / np.var(true))


def main(run: str, root: str) -> None:
    net, cfg, _ = load_trained_model(run)
    if cfg.model.arch != "combined":
        raise SystemExit(f"{run}: the probe reads the combined arch's pair features, "
                         f"this run is {cfg.model.arch!r}")
    nets = features(net, cfg.data.height, cfg.data.width)
    train = pairs(nets, Path(root), "train_files.txt", cfg.data.height, cfg.data.width)
    test = pairs(nets, Path(root), "test_files.txt", cfg.data.height, cfg.data.width)
    print(json.dumps({
        "run": run, "data": root, "train_pairs": len(train["true"]), "test_pairs": len(test["true"]),
        "network_own_r2": _r2(test["own"], test["true"]),
        "network_own_correlation": float(np.corrcoef(test["own"], test["true"])[0, 1]),
        "ridge_r2_test": {kind: {f"{lam:g}": ridge_r2(train[kind], train["true"], test[kind],
                                                       test["true"], lam) for lam in RIDGE}
                          for kind in ("pair", "hidden")},
        "ridge_r2_train_pair": {f"{lam:g}": ridge_r2(train["pair"], train["true"], train["pair"],
                                                     train["true"], lam) for lam in RIDGE}},
        indent=1))


if __name__ == "__main__":
    main(sys.argv[1], sys.argv[2])

# The shared part of yaw_vs_truth.py and focus_of_expansion.py: a trained run's motion
# outputs (inference mode, latest checkpoint) on the first 48 (t, t-1) pairs of the first test
# drive of data/camera_CAMERA, with the ground-truth relative poses of those pairs.
import numpy as np, tensorflow as tf
from pathlib import Path
from st_monodepth.training import load_trained_model
from st_monodepth.data import kitti
from st_monodepth import evaluation


def motion_on_test_pairs(run, cam, n=48, checkpoint=None):
    """``(outputs of model.motion_net, [n, 4, 4] ground-truth relative poses)``; the run's
    latest checkpoint unless ``checkpoint`` (a path prefix such as RUN/checkpoints/ckpt-500)."""
    model, cfg, _ = load_trained_model(run, checkpoint)
    root = Path(f'data/camera_{cam}')
    test = kitti.read_split(root / 'splits' / 'test_files.txt')
    drive = sorted({e.drive for e in test})[0]
    entries = [e for e in test if e.drive == drive]
    rel = evaluation.relative_poses_from_absolute(kitti.read_poses(root / 'gt' / drive / 'poses.txt'))
    S = kitti.RawDataset(root / 'raw', entries, src_offsets=(-1,)).samples[:n]
    H, W = cfg.data.height, cfg.data.width
    rs = lambda p: tf.image.resize(kitti.read_image(p)[None].astype(np.float32) / 255., (H, W))
    A = tf.concat([rs(s.left[0]) for s in S], 0); B = tf.concat([rs(s.left[1]) for s in S], 0)
    out = {k: v.numpy() for k, v in model.motion_net([A, B], training=False).items()}
    return out, np.asarray(rel)[np.array([s.entry.frame for s in S]) - 1]

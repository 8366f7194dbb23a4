# x0, fx and the predicted translation over 48 (t, t-1) pairs of the first test drive: the
# focus of expansion x0 + fx t_x / t_z that forward motion pins, against the truth.
#   .venv/bin/python results/motion_code_collapse/focus_of_expansion.py RUN_DIR CAMERA
# (CAMERA: reads data/camera_CAMERA; for the demo's data link data/camera_demo -> data/synthetic_cpu)
import sys, numpy as np, tensorflow as tf
from pathlib import Path
from st_monodepth.training import load_trained_model
from st_monodepth.data import kitti
from st_monodepth import evaluation
run = sys.argv[1]; cam = sys.argv[2]
model, cfg, intr = load_trained_model(run)
root = Path(f'data/camera_{cam}')
test = kitti.read_split(root/'splits'/'test_files.txt')
drive = sorted({e.drive for e in test})[0]
entries = [e for e in test if e.drive == drive]
rel = evaluation.relative_poses_from_absolute(kitti.read_poses(root/'gt'/drive/'poses.txt'))
ds = kitti.RawDataset(root/'raw', entries, src_offsets=(-1,))
H, W = cfg.data.height, cfg.data.width
S = ds.samples[:48]
rs = lambda p: tf.image.resize(kitti.read_image(p)[None].astype(np.float32)/255., (H, W))
A = tf.concat([rs(s.left[0]) for s in S], 0); B = tf.concat([rs(s.left[1]) for s in S], 0)
out = model.motion_net([A, B], training=False)
T = out['translation'].numpy().reshape(-1, 3); K = out['intrinsics'].numpy().reshape(-1, 4)
gt_t = np.array([r[:3, 3] for r in rel])[np.array([s.entry.frame for s in S]) - 1]
foe = K[:, 2] + K[:, 0] * T[:, 0] / T[:, 2]
print(run, 'x0 %.1f fx %.1f | t_x/t_z pred %.4f gt %.4f | FOE pred %.1f' % (
    K[:, 2].mean(), K[:, 0].mean(), (T[:, 0] / T[:, 2]).mean(), (gt_t[:, 0] / gt_t[:, 2]).mean(), foe.mean()))

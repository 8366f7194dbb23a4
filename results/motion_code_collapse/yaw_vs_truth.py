# Predicted yaw (inference mode, the training run's latest checkpoint) on 48 (t, t-1) pairs
# of the first test drive against the ground truth: spread, correlation, slope; and t_z.
#   .venv/bin/python results/motion_code_collapse/yaw_vs_truth.py RUN_DIR CAMERA
import sys, numpy as np, tensorflow as tf, cv2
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
g = np.array([cv2.Rodrigues(r[:3,:3])[0][:,0] for r in rel])
ds = kitti.RawDataset(root/'raw', entries, src_offsets=(-1,))
H, W = cfg.data.height, cfg.data.width
S = ds.samples[:48]
rs = lambda p: tf.image.resize(kitti.read_image(p)[None].astype(np.float32)/255., (H, W))
A = tf.concat([rs(s.left[0]) for s in S], 0); B = tf.concat([rs(s.left[1]) for s in S], 0)
out = model.motion_net([A, B], training=False)
R = out['rotation'].numpy(); T = out['translation'].numpy()
gi = g[np.array([s.entry.frame for s in S]) - 1]
print('pred r_y std %.4f gt r_y std %.4f corr %.2f slope %.2f | t_z mean %.3f std %.3f' % (R[:,1].std(), gi[:,1].std(), np.corrcoef(R[:,1], gi[:,1])[0,1], np.polyfit(gi[:,1], R[:,1], 1)[0], T[:,2].mean(), T[:,2].std()))

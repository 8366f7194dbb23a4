# Per encoder block: fraction of channels that are zero on all 16 test frames, and the
# frame-to-frame spread (std over frames, averaged over positions and channels) of the
# pre-activation. "out dead" applies ReLU whatever the run used. Run from the repo root:
#   .venv/bin/python results/motion_code_collapse/encoder_spread.py RUN_DIR CAMERA
# (CAMERA: kitti | wide | narrow, reads data/camera_CAMERA; `make intrinsics-recovery` makes it)
import sys, numpy as np, tensorflow as tf
from pathlib import Path
from st_monodepth.training import load_trained_model
from st_monodepth.data import kitti
run = sys.argv[1]; cam = sys.argv[2]
model, cfg, intr = load_trained_model(run)
root = Path(f'data/camera_{cam}')
test = kitti.read_split(root/'splits'/'test_files.txt')
ds = kitti.RawDataset(root/'raw', test[:40], src_offsets=(-1,))
H, W = cfg.data.height, cfg.data.width
A = tf.concat([tf.image.resize(kitti.read_image(s.left[0])[None].astype(np.float32)/255., (H, W)) for s in ds.samples[:16]], 0)
enc = model.encoder
x = A
for i, (st, cv) in enumerate(zip(enc.strided, enc.convs)):
    s = st(x); pre = cv(s); x = tf.nn.relu(pre)
    sn, pn, xn = s.numpy(), pre.numpy(), x.numpy()
    dead_s = (sn.reshape(-1, sn.shape[-1]) == 0).all(0).mean()
    dead_x = (xn.reshape(-1, xn.shape[-1]) == 0).all(0).mean()
    print(f'block{i+1} {xn.shape} strided dead ch {dead_s:.2f} out dead ch {dead_x:.2f} pre mean {pn.mean():.3f} pre std-over-samples {pn.std(0).mean():.4f} out mean {xn.mean():.4f}')

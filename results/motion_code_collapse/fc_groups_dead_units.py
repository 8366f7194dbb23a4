# Where the pose output's pair-to-pair spread dies, per stage: the FC groups' input (the
# pair's features), each hidden layer and the output of each FC group, on 32 test pairs
# (t, t-1) of a camera's first test drive. "dead" = the fraction of units that are exactly 0
# on every pair (meaningful for ReLU only; a leaky ReLU is never exactly 0); "spread" = the
# std over pairs, averaged over units. Run from the repo root:
#   .venv/bin/python results/motion_code_collapse/fc_groups_dead_units.py RUN_DIR DATA_ROOT
import sys, numpy as np, tensorflow as tf
from pathlib import Path
from st_monodepth.training import load_trained_model
from st_monodepth.data import kitti
run, root = sys.argv[1], Path(sys.argv[2])
model, cfg, intr = load_trained_model(run, sys.argv[3] if len(sys.argv) > 3 else None)
test = kitti.read_split(root/'splits'/'test_files.txt')
ds = kitti.RawDataset(root/'raw', test[:200], src_offsets=(-1,))
H, W = cfg.data.height, cfg.data.width
def load(p): return tf.image.resize(kitti.read_image(p)[None].astype(np.float32)/255., (H, W))
smp = ds.samples[::6][:32]
It = tf.concat([load(s.left[0]) for s in smp], 0)
Is = tf.concat([load(s.left[1]) for s in smp], 0)
codes = [model._frame_code(model.encoder.encode(x, with_masks=False)[0]) for x in (It, Is)]
f = model.pair_features(codes).numpy()
def stats(name, x):
    x = np.asarray(x)
    dead = (x == 0).all(0).mean()
    print(f"  {name:14s} dead {dead:5.2f}  spread {x.std(0).mean():.2e}  mean|x| {np.abs(x).mean():.2e}")
print(run)
stats("code", f)
for hn in ("rotation_head", "translation_head", "intrinsics_head"):
    h = getattr(model, hn); x = f
    print(hn)
    for i, l in enumerate(h.hidden):
        x = l(x).numpy(); stats(f"fc{i+1}", x)
    o = h.out(x).numpy(); stats("out", o)

# Does the temporal loss tell each pair which way its yaw (or its forward translation t_z) is
# wrong? 84 (t, t-1) pairs of the first three drives of a synthetic camera, at 256x64, the
# loss's 4 scales (SSIM + L1, valid pixels). Rotation and translation are the ground truth's,
# or the mean motion of the 84 pairs for every pair (what a constant pose head predicts); then
# the component is set to the pairs' mean and the per-pair loss is differentiated in it
# (central difference). Printed: how often -dL/dc has the sign of the pair's true c minus the
# mean, and the mean loss against an offset added to every pair's true c.
#   .venv/bin/python results/motion_code_collapse/motion_signal.py {yaw,t_z} DATA_ROOT [FX_SCALE | RUN_DIR]
# Depth and K: the ground truth (K with fx, fy times FX_SCALE), or the run's own disparity
# and learned K (its latest checkpoint).
import sys, numpy as np, tensorflow as tf
from pathlib import Path
from st_monodepth import losses
sys.path.insert(0, str(Path(__file__).parent))
from training_pairs import strided_pairs, temporal_loss_per_pair, true_disparities

H, W, SCALES = 64, 256, 4
component, root = sys.argv[1], Path(sys.argv[2])
arg = sys.argv[3] if len(sys.argv) > 3 else "1.0"
# (array, index, finite-difference step, offsets) of each component; yaw in rad, t_z in m
WHICH = {"yaw": ("rotation", 1, 2e-3, np.linspace(-0.04, 0.04, 9)),
         "t_z": ("translation", 2, 2e-2, np.linspace(-0.4, 0.4, 9))}[component]
pairs = strided_pairs(root, H, W)
targets, sources, depths = pairs["target"], pairs["source"], pairs["depth"]
axis_angle, translation, K = pairs["axis_angle"], pairs["translation"], pairs["K"]
meta = {"baseline": pairs["baseline_m"]}
n = len(targets)

disps = None
if Path(arg).is_dir():
    from st_monodepth.training import load_trained_model
    model, _, K = load_trained_model(arg)
    K = np.asarray(K, np.float32)
    disps = [d[..., 0] for d in model.depth(tf.constant(targets))]
    label = f"the run's depth and K {np.round(K, 1).tolist()}"
else:
    K = K * np.array([float(arg), float(arg), 1, 1], np.float32)
    label = f"ground-truth depth, K {np.round(K, 1).tolist()}"

tgt, src = (losses.image_pyramid(tf.constant(x), SCALES) for x in (targets, sources))
if disps is None:
    disps = true_disparities(depths, K, meta["baseline"], SCALES)
K_pairs = tf.constant(np.tile(K, (n, 1)))
baselines = np.full(n, meta["baseline"], np.float32)


def per_pair_loss(rotation, trans):
    """The temporal term of each pair, summed over the scales (losses.temporal_error_map,
    averaged over each pair's valid pixels)."""
    return temporal_loss_per_pair(tgt, src, disps, rotation, trans, K_pairs, baselines).numpy()


array, index, eps, offsets = WHICH
truth = (axis_angle if array == "rotation" else translation)[:, index]
print(f"{root.name}, {label}: {n} pairs, true {component} std {truth.std():.4f}")
for name, rot, trans in [("true motion", axis_angle, translation),
                         ("mean motion", np.tile(axis_angle.mean(0), (n, 1)),
                          np.tile(translation.mean(0), (n, 1)))]:
    def at(c):
        r, t = rot.copy(), trans.copy()
        (r if array == "rotation" else t)[:, index] = c
        return per_pair_loss(r, t)
    slope = (at(truth.mean() + eps) - at(truth.mean() - eps)) / (2 * eps)
    agree = np.mean(np.sign(-slope) == np.sign(truth - truth.mean()))
    curve = " ".join(f"{o:+.2f}:{at(truth + o).mean():.3f}" for o in offsets)
    print(f"  {name}: sign of -dL/d{component} at the mean = sign of the true residual on "
          f"{agree:.0%} of pairs\n    mean loss vs offset: {curve}")

# How much of the true yaw can a linear read-out find in the FC groups' input (the pair's
# codes)? 400 random (t, t-1) training pairs of a synthetic camera; ridge regression on the
# standardised features, 5-fold cross-validated R^2 (1 = exact, 0 = no better than the mean).
#   .venv/bin/python results/motion_code_collapse/code_yaw_decoding.py DATA_ROOT (RUN_DIR | init:SEED)
# init:SEED is the cpu preset's model as built for train.seed SEED, before any training.
import sys, numpy as np, cv2
from pathlib import Path
from training_pairs import fc_input, random_training_pairs
from st_monodepth.data import kitti
from st_monodepth import evaluation
from st_monodepth.config import Config
from st_monodepth.model import build_model

root, which = Path(sys.argv[1]), sys.argv[2]
if which.startswith("init:"):
    cfg = Config.load("experiments/configs/cpu.yaml")
    model = build_model(cfg.model, cfg.data.height, cfg.data.width, seed=int(which[5:]))
else:
    from st_monodepth.training import load_trained_model
    model, cfg, _ = load_trained_model(which)
H, W = cfg.data.height, cfg.data.width
samples = random_training_pairs(root, 400)
relative = {}


def rel_of(s):
    if s.entry.drive not in relative:
        relative[s.entry.drive] = evaluation.relative_poses_from_absolute(
            kitti.read_poses(root / "gt" / s.entry.drive / "poses.txt"))
    return relative[s.entry.drive][s.entry.frame - 1]


yaw = np.array([cv2.Rodrigues(rel_of(s)[:3, :3])[0][1, 0] for s in samples])
F = np.concatenate([fc_input(model, samples[i:i + 50], H, W).numpy()
                    for i in range(0, len(samples), 50)]).astype(np.float64)
F = F[:, F.std(0) > 0]
if F.shape[1] == 0:
    sys.exit(f"{root.name} {which}: no live features (every feature is the same on all 400 pairs)")


def cv_r2(X, t, lam):
    idx = np.arange(len(t)); pred = np.zeros_like(t)
    for fold in np.array_split(idx, 5):
        train = np.setdiff1d(idx, fold)
        mu, sd = X[train].mean(0), X[train].std(0) + 1e-12
        A = (X[train] - mu) / sd
        w = np.linalg.solve(A.T @ A + lam * np.eye(A.shape[1]), A.T @ (t[train] - t[train].mean()))
        pred[fold] = ((X[fold] - mu) / sd) @ w + t[train].mean()
    return 1 - ((pred - t) ** 2).sum() / ((t - t.mean()) ** 2).sum()


best = max((cv_r2(F, yaw, lam), lam) for lam in (1e2, 1e3, 1e4, 1e5))
print(f"{root.name} {which}: {F.shape[1]} live features, spread {F.std(0).mean():.2e}; "
      f"true yaw std {yaw.std():.4f}; best cross-validated R^2 of yaw {best[0]:.2f} "
      f"(ridge lambda {best[1]:g})")

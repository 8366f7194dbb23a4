# The FC groups' input and first layers of the cpu preset's model as built for each training
# seed, before any training, on 64 random (t, t-1) training pairs of a synthetic camera:
# the input's mean size and spread over pairs, and per pose group each hidden layer's
# pre-activation (spread over pairs against its mean size, and the share of units that are
# on for some / for all pairs).
#   .venv/bin/python results/motion_code_collapse/initial_code_size.py DATA_ROOT SEED[,SEED...]
# A range FIRST-LAST of seeds prints the input's line only, largest first (a scan for seeds).
import sys

import numpy as np
from pathlib import Path

from st_monodepth.config import Config
from st_monodepth.model import build_model
from training_pairs import fc_input, random_training_pairs

root, which = Path(sys.argv[1]), sys.argv[2]
scan = "-" in which
seeds = (range(int(which.split("-")[0]), int(which.split("-")[1]) + 1) if scan else
         [int(s) for s in which.split(",")])
cfg = Config.load("cpu")
H, W = cfg.data.height, cfg.data.width
samples = random_training_pairs(root, 64)
lines = []
for seed in seeds:
    model = build_model(cfg.model, H, W, seed=seed)
    features = fc_input(model, samples, H, W)
    F = features.numpy()
    lines.append((np.abs(F).mean(), f"{root.name} seed {seed}: FC input mean size "
                  f"{np.abs(F).mean():.2e}, spread over pairs {F.std(0).mean():.2e}, "
                  f"{100 * np.mean(F.std(0) == 0):.0f} % constant"))
    if scan:
        continue
    print(lines[-1][1])
    for name in ("translation_head", "rotation_head"):
        x, parts = features, []
        for layer in getattr(model, name).hidden:
            z = (x @ layer.kernel + layer.bias).numpy()
            on = (z > 0).mean(0)
            parts.append(f"{layer.name}: spread {z.std(0).mean():.2e} / mean size "
                         f"{np.abs(z.mean(0)).mean():.2e}, on for some {100 * np.mean(on > 0):.0f} "
                         f"% / all {100 * np.mean(on == 1):.0f} %")
            x = layer(x)
        print("  " + "; ".join(parts))
if scan:
    print("\n".join(line for _, line in sorted(lines, reverse=True)))

"""Held-out trajectory error of a training run's checkpoints, and of their weights averaged.

    python results/longer_training/checkpoint_trajectory.py RUN DATA [--every K] [--average 4,8]

RUN is a training run folder (``runs/.../run``), DATA the synthetic dataset it trained on
(``data/synthetic_cpu``). Every K-th checkpoint (counted from the newest) is scored on the
dataset's odometry sequences as the demo scores the final one: frame-to-frame motions chained,
SE(3)-aligned, no scale. ``--average`` also scores the mean of the newest N checkpoints'
weights, with the newest checkpoint's learned intrinsics. Prints one JSON object: step (or
``average_last_N``) -> per-sequence t_ate and their mean (m). ``--trajectories DIR`` also
writes each scored checkpoint's chained poses to ``DIR/<step>/trajectories/NN_pred.txt``,
the layout ``results/trajectory_errors/decompose.py`` reads.
"""
import argparse
import json
from pathlib import Path

import numpy as np

from st_monodepth.checkpoints import checkpoint_prefixes, checkpoint_step
from st_monodepth.evaluation import protocols
from st_monodepth.export import DepthMotionModule, read_observability
from st_monodepth.rundir import RunDir
from st_monodepth.training import load_trained_model

p = argparse.ArgumentParser()
p.add_argument("run", type=Path)
p.add_argument("data", type=Path)
p.add_argument("--every", type=int, default=1)
p.add_argument("--average", default="")
p.add_argument("--trajectories", type=Path)
args = p.parse_args()
prefixes = checkpoint_prefixes(RunDir(args.run).checkpoints)
sequences = sorted(p.name for p in (args.data / "odometry" / "sequences").iterdir())


def score(net, cfg, intrinsics, name):
    module = DepthMotionModule(net, RunDir(args.run).baseline_m(), intrinsics, cfg.data.height,
                               cfg.data.width, read_observability(args.run, cfg.model.intrinsics))
    out_dir = None if args.trajectories is None else args.trajectories / name / "trajectories"
    odom = protocols.evaluate_odometry(module, args.data / "odometry", sequences, out_dir=out_dir)
    t = [round(float(odom[s]["t_ate"]), 3) for s in sequences]
    return {"t_ate": t, "mean": round(float(np.mean(t)), 4)}


out, weights = {}, []
for i, prefix in enumerate(prefixes):
    net, cfg, intrinsics = load_trained_model(args.run, prefix)
    weights.append([w.copy() for w in net.get_weights()])
    if (len(prefixes) - 1 - i) % args.every == 0:
        out[checkpoint_step(prefix)] = score(net, cfg, intrinsics, str(checkpoint_step(prefix)))
for n in [int(k) for k in args.average.split(",") if k]:
    net.set_weights([np.mean(ws, axis=0) for ws in zip(*weights[-n:])])
    out[f"average_last_{n}"] = score(net, cfg, intrinsics, f"average_last_{n}")
print(json.dumps(out))

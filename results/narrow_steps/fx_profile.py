# Where is the temporal loss's minimum in fx, at a trained run's depth? For each fx on a grid,
# every pair's 6-DoF pose is re-optimised (Adam from the true pose) with the disparity held,
# so that z = B fx / d moves with fx as it does in the method (losses.temporal_error_map).
# What is left after that is how much the loss itself prefers one fx. decision_rule.txt,
# question 5.
#   .venv/bin/python results/narrow_steps/fx_profile.py RUN_DIR --profile {A,B,C,D} --out J
# A: the run's disparity and its learned fy, x0, y0. B: the true disparity (ground-truth depth
# at the true fx) and the true fy, x0, y0. C: the run's disparity with the true fy, x0, y0.
# D: as A with fy = fx (square pixels, as every synthetic camera has), moving with the scan.
# Pairs: 84 training (t, t-1) pairs of the run's data (training_pairs.strided_pairs).
import argparse, json, sys, time
from pathlib import Path

import numpy as np
import tensorflow as tf

from st_monodepth import losses
from st_monodepth.rundir import RunDir
from st_monodepth.training import load_trained_model

sys.path.insert(0, str(Path(__file__).parents[1] / "motion_code_collapse"))
from training_pairs import strided_pairs, temporal_loss_per_pair, true_disparities

GRID = (0.90, 0.93, 0.95, 0.96, 0.97, 0.98, 0.99, 1.00, 1.01, 1.02, 1.04)
# Pose parameters are optimised in these units, so one Adam step moves each by a similar
# share of its per-frame size (yaw ~1e-2 rad, forward ~1 m).
ROTATION_UNIT_RAD, TRANSLATION_UNIT_M = 0.01, 0.1


def profile(pairs, disps, K, fx_truth, iterations, lr, square_pixels=False):
    """Per fx of GRID x fx_truth: the mean per-pair loss after re-optimising every pair's
    pose (Adam, from the true pose; step size ``lr`` in the units above, 10x smaller over the
    second half). ``K``: (fx, fy, x0, y0) whose fy, x0, y0 are held, or with
    ``square_pixels`` only x0, y0, and fy = fx."""
    tgt, src = (losses.image_pyramid(tf.constant(pairs[k]), len(disps))
                for k in ("target", "source"))
    n = len(pairs["target"])
    baseline = tf.fill([n], pairs["baseline_m"])
    held = tf.constant(np.tile(np.asarray(K, np.float32)[1:], (n, 1)))

    def loss_of(params, fx):
        fy = tf.fill([n, 1], fx) if square_pixels else held[:, :1]
        K_n = tf.concat([tf.fill([n, 1], fx), fy, held[:, 1:]], 1)
        return temporal_loss_per_pair(tgt, src, disps, params[:, :3] * ROTATION_UNIT_RAD,
                                      params[:, 3:] * TRANSLATION_UNIT_M, K_n, baseline)

    @tf.function(jit_compile=True)
    def adam_step(params, fx, m, v, t, rate):
        with tf.GradientTape() as tape:
            tape.watch(params)
            loss = loss_of(params, fx)
            total = tf.reduce_sum(loss)
        grad = tape.gradient(total, params)
        t = t + 1.0
        m = 0.9 * m + 0.1 * grad
        v = 0.999 * v + 0.001 * grad ** 2
        params = params - rate * (m / (1 - 0.9 ** t)) / (tf.sqrt(v / (1 - 0.999 ** t)) + 1e-8)
        return params, tf.reduce_mean(loss), m, v, t

    start = np.concatenate([pairs["axis_angle"] / ROTATION_UNIT_RAD,
                            pairs["translation"] / TRANSLATION_UNIT_M], 1).astype(np.float32)
    rows = []
    for scale in GRID:
        fx = tf.constant(scale * fx_truth, tf.float32)
        params = tf.constant(start)
        m, v, t = tf.zeros_like(params), tf.zeros_like(params), tf.constant(0.0)
        history = []
        for i in range(iterations):
            rate = tf.constant(lr if i < iterations // 2 else lr / 10, tf.float32)
            params, loss, m, v, t = adam_step(params, fx, m, v, t, rate)
            history.append(float(loss))
        pose = params.numpy()
        rows.append({"fx_over_truth": scale, "fx_px": float(fx),
                     "loss": float(tf.reduce_mean(loss_of(params, fx))),
                     "loss_at_start": history[0], "loss_at_half": history[iterations // 2 - 1],
                     "loss_change_last_10pct": history[-1] - history[int(iterations * 0.9)],
                     "yaw_rad_mean_abs": float(np.mean(np.abs(pose[:, 1])) * ROTATION_UNIT_RAD),
                     "t_z_m_mean": float(np.mean(pose[:, 5]) * TRANSLATION_UNIT_M)})
        r = rows[-1]
        print(f"fx {scale:.2f} x truth: loss {r['loss']:.6f} (start {r['loss_at_start']:.6f}, "
              f"half-way {r['loss_at_half']:.6f}, last 10 % {r['loss_change_last_10pct']:+.1e}); "
              f"mean |yaw| {r['yaw_rad_mean_abs']:.5f} rad, mean t_z {r['t_z_m_mean']:.3f} m",
              flush=True)
    return rows


def argmin_parabola(rows) -> float:
    """fx / truth at the vertex of the parabola through the lowest grid point and its two
    neighbours (the grid's end point when the lowest is at an end)."""
    x = np.array([r["fx_over_truth"] for r in rows])
    y = np.array([r["loss"] for r in rows])
    i = int(np.argmin(y))
    if i in (0, len(x) - 1):
        return float(x[i])
    a, b, _ = np.polyfit(x[i - 1:i + 2], y[i - 1:i + 2], 2)
    return float(-b / (2 * a))


def main():
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("run_dir")
    ap.add_argument("--profile", choices="ABCD", required=True)
    ap.add_argument("--iterations", type=int, default=300)
    ap.add_argument("--lr", type=float, default=0.02)
    ap.add_argument("--out", required=True)
    args = ap.parse_args()
    started = time.time()
    run = RunDir(args.run_dir)
    info = run.read_data_info()
    root = Path(info["data_root"]).parent
    model, cfg, learned = load_trained_model(run.path)
    H, W = cfg.data.height, cfg.data.width
    pairs = strided_pairs(root, H, W)
    truth = np.asarray(info["intrinsics_gt_at_working_resolution"], np.float32)
    scales = cfg.loss.num_scales
    if args.profile == "B":
        disps = true_disparities(pairs["depth"], truth, pairs["baseline_m"], scales)
    else:
        disps = [d[..., 0] for d in model.depth(tf.constant(pairs["target"]))]
    K = truth if args.profile in "BC" else np.asarray(learned, np.float32)
    rows = profile(pairs, disps, K, float(truth[0]), args.iterations, args.lr,
                   square_pixels=args.profile == "D")
    result = {"run": str(run.path), "profile": args.profile, "pairs": len(pairs["target"]),
              "held_fy_x0_y0_px": np.asarray(K[1:]).round(3).tolist(),
              "fy": "= fx" if args.profile == "D" else "held",
              "learned_K_px": np.asarray(learned).round(3).tolist(),
              "truth_K_px": truth.round(3).tolist(),
              "iterations": args.iterations, "lr": args.lr,
              "argmin_fx_over_truth": argmin_parabola(rows), "rows": rows,
              "wall_time_s": round(time.time() - started, 1)}
    Path(args.out).write_text(json.dumps(result, indent=1) + "\n")
    print(f"argmin fx / truth {result['argmin_fx_over_truth']:.4f}; learned fx / truth "
          f"{learned[0] / truth[0]:.4f}")


if __name__ == "__main__":
    main()

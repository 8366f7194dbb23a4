"""One process's cpu-preset training step (combined, the given precision) timed in turn with
the bench's ceiling convolution. Run it with and without XLA's oneDNN flags (XLA_FLAGS is read
once per process) and compare the paired fractions:

    XLA_FLAGS=--xla_cpu_use_onednn=true python results/xla_onednn/time_cpu_step.py ROUNDS [PRECISION]
"""
import json, os, statistics, sys, time
from st_monodepth.bench.steps import (_model_precision, _train_setup, ceiling_conv,
                                      counted_step_gflops, time_in_turn)
from st_monodepth.config import Config

rounds = int(sys.argv[1])
precision = sys.argv[2] if len(sys.argv) > 2 else "float32"
cfg = Config.load("cpu").override([f"train.precision={precision}"])
with _model_precision(cfg):
    _, step, batch = _train_setup(cfg)
    t0 = time.perf_counter()
    first = float(step(batch, 1.0)[0]["loss"])
    compile_s = time.perf_counter() - t0
    losses = [float(step(batch, 1.0)[0]["loss"]) for _ in range(3)]

    def call():
        float(step(batch, 1.0)[0]["loss"])

    times, conv = time_in_turn([call], rounds, 2, ceiling_conv())
    gflops = counted_step_gflops(cfg)
print(json.dumps({"xla_flags": os.environ.get("XLA_FLAGS", ""), "precision": precision,
                  "first_loss": first, "next_losses": losses, "compile_s": compile_s,
                  "step_ms": 1e3 * statistics.median(times[0]),
                  "conv_gflops_median": statistics.median(conv),
                  "paired_fraction_fp32": statistics.median(
                      gflops / s / c for s, c in zip(times[0], conv)),
                  "step_gflops": gflops}))

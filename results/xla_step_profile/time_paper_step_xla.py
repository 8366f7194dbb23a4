"""The paper-size training step in TensorFlow's graph (oneDNN's kernels, the paper preset's
default) against the whole step compiled by XLA with oneDNN calls (``train.xla_kernels``
auto), both built in one process and timed in turn with the bench's ceiling convolution:

    python results/xla_step_profile/time_paper_step_xla.py ROUNDS [PRECISION]
"""
import json, statistics, sys, time
from st_monodepth.bench.steps import _model_precision, _train_setup, ceiling_conv, time_in_turn, counted_step_gflops
from st_monodepth.config import Config
rounds = int(sys.argv[1]); precision = sys.argv[2] if len(sys.argv) > 2 else "float32"
out = {}; calls = []
for jit in ("false", "true"):
    cfg = Config.load("paper").override([f"train.precision={precision}", f"train.jit_compile={jit}"])
    with _model_precision(cfg):
        _, step, batch = _train_setup(cfg)
        t0 = time.perf_counter(); first = float(step(batch, 1.0)[0]["loss"]); c = time.perf_counter() - t0
        out[jit] = {"first_loss": first, "compile_s": c, "xla_onednn": step.xla_onednn}
        calls.append(lambda s=step, b=batch: float(s(b, 1.0)[0]["loss"]))
        print(jit, out[jit], flush=True)
times, conv = time_in_turn(calls, rounds, 1, ceiling_conv())
cfg = Config.load("paper").override([f"train.precision={precision}"])
g = counted_step_gflops(cfg)
for jit, t in zip(("false", "true"), times):
    out[jit].update(step_s=statistics.median(t), paired=statistics.median(g / s / c for s, c in zip(t, conv)))
out["xla_speedup_paired"] = statistics.median(a / b for a, b in zip(*times))
print(json.dumps({"precision": precision, "gflops": g, "conv": statistics.median(conv), **out}, indent=1))

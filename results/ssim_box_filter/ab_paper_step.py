"""The paper-size training step with SSIM's 3x3 means as shifted slices against one depthwise
convolution each, both steps built in one process (TensorFlow's graph, oneDNN's kernels) and
timed in turn with the bench's ceiling convolution:

    python results/ssim_box_filter/ab_paper_step.py ROUNDS [PRECISION]

The slices step is traced with ``losses.runs_onednn_kernels`` answering False, which is the
only thing that differs.
"""
import json, statistics, sys, time

from st_monodepth import losses
from st_monodepth.bench.steps import (_model_precision, _train_setup, ceiling_conv,
                                      counted_step_gflops, time_in_turn)
from st_monodepth.config import Config

rounds = int(sys.argv[1])
precision = sys.argv[2] if len(sys.argv) > 2 else "float32"
cfg = Config.load("paper").override([f"train.precision={precision}"])
report, calls = {}, []
with _model_precision(cfg):
    for form in ("slices", "depthwise"):
        saved = losses.runs_onednn_kernels
        if form == "slices":
            losses.runs_onednn_kernels = lambda: False
        try:
            _, step, batch = _train_setup(cfg)
            t0 = time.perf_counter()
            first = float(step(batch, 1.0)[0]["loss"])       # traced here
            report[form] = {"first_loss": first, "trace_and_first_s": time.perf_counter() - t0}
        finally:
            losses.runs_onednn_kernels = saved
        report[form]["next_losses"] = [float(step(batch, 1.0)[0]["loss"]) for _ in range(2)]
        calls.append(lambda s=step, b=batch: float(s(b, 1.0)[0]["loss"]))
    times, conv = time_in_turn(calls, rounds, 1, ceiling_conv())
gflops = counted_step_gflops(cfg)
for form, t in zip(("slices", "depthwise"), times):
    report[form].update(step_s=statistics.median(t), paired_fraction_fp32=statistics.median(
        gflops / s / c for s, c in zip(t, conv)))
report["depthwise_speedup_paired"] = statistics.median(a / b for a, b in zip(*times))
print(json.dumps({"precision": precision, "rounds": rounds, "step_gflops": gflops,
                  "conv_gflops_median": statistics.median(conv), **report}, indent=1))

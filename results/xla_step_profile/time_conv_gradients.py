"""The cpu preset's training step with TensorFlow's convolution gradients against the forward
form (``model.conv_gradients``), built and timed in turn in one process with the bench's
ceiling convolution, and the oneDNN calls XLA made of each step's convolutions:

    python results/xla_step_profile/time_conv_gradients.py ROUNDS [PRECISION] [DUMP_DIR]

XLA's flags (``train.xla_kernels``, default auto) are the same for both variants: they are
process-wide. With DUMP_DIR, XLA writes each compiled module's optimised HLO there, and the
counts of ``__onednn$convolution`` against plain ``convolution`` instructions are reported per
variant (the modules compiled while building that variant's step).
"""
import glob, json, os, re, statistics, sys, time

rounds = int(sys.argv[1])
precision = sys.argv[2] if len(sys.argv) > 2 else "float32"
dump = sys.argv[3] if len(sys.argv) > 3 else None
if dump:
    os.environ["XLA_FLAGS"] = (os.environ.get("XLA_FLAGS", "")
                               + f" --xla_dump_to={dump} --xla_dump_hlo_as_text").strip()

from st_monodepth.bench.steps import (_model_precision, _train_setup, ceiling_conv,
                                      counted_step_gflops, time_in_turn)
from st_monodepth.config import Config


def hlo_counts(files):
    counts = {"onednn_convolution": 0, "xla_convolution": 0, "onednn_matmul": 0}
    for f in files:
        text = open(f).read()
        counts["onednn_convolution"] += text.count('custom_call_target="__onednn$convolution"')
        counts["onednn_matmul"] += text.count('custom_call_target="__onednn$matmul"')
        counts["xla_convolution"] += len(re.findall(r"= \S+ convolution\(", text))
    return counts


def optimised_files():
    return set(glob.glob(os.path.join(dump, "*after_optimizations.txt"))) if dump else set()


variants = ["tensorflow", "forward"]
steps, report = [], {}
with _model_precision(Config.load("cpu").override([f"train.precision={precision}"])):
    for gradients in variants:
        cfg = Config.load("cpu").override([f"train.precision={precision}",
                                           f"model.conv_gradients={gradients}"])
        before = optimised_files()
        _, step, batch = _train_setup(cfg)
        t0 = time.perf_counter()
        first = float(step(batch, 1.0)[0]["loss"])
        compile_s = time.perf_counter() - t0
        losses = [float(step(batch, 1.0)[0]["loss"]) for _ in range(3)]
        report[gradients] = {"first_loss": first, "next_losses": losses,
                             "compile_s": compile_s, "xla_onednn": step.xla_onednn}
        if dump:
            report[gradients]["hlo"] = hlo_counts(sorted(optimised_files() - before))
        steps.append((step, batch))

    calls = [lambda s=s, b=b: float(s(b, 1.0)[0]["loss"]) for s, b in steps]
    times, conv = time_in_turn(calls, rounds, 2, ceiling_conv())
    gflops = counted_step_gflops(cfg)
for gradients, t in zip(variants, times):
    report[gradients].update({
        "step_ms": 1e3 * statistics.median(t),
        "paired_fraction_fp32": statistics.median(gflops / s / c for s, c in zip(t, conv))})
# the tensorflow step's time over the forward one's, per round: > 1 where forward is faster
report["forward_speedup_paired"] = statistics.median(
    a / b for a, b in zip(times[0], times[1]))
print(json.dumps({"xla_flags": os.environ.get("XLA_FLAGS", ""), "precision": precision,
                  "rounds": rounds, "step_gflops": gflops,
                  "conv_gflops_median": statistics.median(conv), **report}, indent=1))

"""Paper-size train steps of several override sets, built in one process and timed in turn."""
import json, statistics, sys, time
from st_monodepth.bench.steps import (_model_precision, _train_setup, ceiling_conv,
                                      counted_step_gflops, time_in_turn)
from st_monodepth.config import Config

rounds = int(sys.argv[1]); preset = sys.argv[2]; variants = [v.split(";") if v else [] for v in sys.argv[3:]]
out = {"variants": sys.argv[3:]}
calls = []
for i, ov in enumerate(variants):
    cfg = Config.load(preset).override(ov)
    with _model_precision(cfg):
        _, step, batch = _train_setup(cfg)
        t0 = time.perf_counter()
        first = float(step(batch, 1.0)[0]["loss"])
        out[f"v{i}_compile_s"] = time.perf_counter() - t0
        out[f"v{i}_losses"] = [first] + [float(step(batch, 1.0)[0]["loss"]) for _ in range(2)]
        print(out, flush=True)
    calls.append((lambda s, b: (lambda: float(s(b, 1.0)[0]["loss"])))(step, batch))
times, conv = time_in_turn(calls, rounds, 1, ceiling_conv())
gflops = counted_step_gflops(Config.load(preset))
for i in range(len(variants)):
    out[f"v{i}_step_s"] = statistics.median(times[i])
    out[f"v{i}_paired"] = statistics.median(gflops / s / c for s, c in zip(times[i], conv))
    out[f"v{i}_times"] = times[i]
out["conv_gflops"] = conv; out["step_gflops"] = gflops
print(json.dumps(out))

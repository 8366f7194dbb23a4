# Run: .venv/bin/python results/bench_epyc_bf16_2e59142_2026-12-24/ab_conv_gradients.py OUT.json (at 23ad887, 2026-12-24 15:54 UTC).
# Paper-size train step (combined, fp32 unless argv[2]), model.conv_gradients forward vs
# tensorflow, alternating in one process.
import statistics, sys, time, json
from st_monodepth.config import Config
from st_monodepth.bench.steps import _model_precision, _train_setup
prec = sys.argv[2] if len(sys.argv) > 2 else "float32"
setups = {}
for cg in ("tensorflow", "forward"):
    cfg = Config.load("paper").override([f"train.precision={prec}", f"model.conv_gradients={cg}"])
    with _model_precision(cfg):
        model, step, batch = _train_setup(cfg)
        loss0 = float(step(batch, 1.0)[0]["loss"].numpy())
        step(batch, 1.0)[0]["loss"].numpy()
    setups[cg] = (step, batch, loss0)
rows = {}
for rnd in range(4):
    for key, (step, batch, _) in setups.items():
        ts = []
        for _ in range(4):
            t = time.perf_counter(); float(step(batch, 1.0)[0]["loss"].numpy()); ts.append(time.perf_counter() - t)
        rows.setdefault(key, []).append(statistics.median(ts))
for k, v in rows.items():
    print(prec, k, "medians per round (s):", [round(x, 3) for x in v], "first loss", setups[k][2])
json.dump({"precision": prec, "rounds_s": rows, "first_loss": {k: v[2] for k, v in setups.items()}}, open(sys.argv[1], "w"), indent=1)

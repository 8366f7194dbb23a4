# Run: .venv/bin/python results/bench_epyc_bf16_2e59142_2026-12-24/ab_jit.py OUT.json (at 1a4351e, 2026-12-24 15:53 UTC).
# cpu preset train step, XLA on vs off, fp32 and bf16, alternating in one process.
import statistics, sys, time, json
from st_monodepth.config import Config
from st_monodepth.bench import steps as S
from st_monodepth.bench.steps import _model_precision, _train_setup
rows = {}
setups = {}
for prec in ("float32", "mixed_bfloat16"):
    for jit in (True, False):
        cfg = Config.load("cpu").override([f"train.precision={prec}", f"train.jit_compile={str(jit).lower()}"])
        with _model_precision(cfg):
            model, step, batch = _train_setup(cfg)
            loss0 = float(step(batch, 1.0)[0]["loss"].numpy())
            for _ in range(3):
                step(batch, 1.0)[0]["loss"].numpy()
        setups[(prec, jit)] = (step, batch, loss0)
for rnd in range(4):
    for key, (step, batch, _) in setups.items():
        ts = []
        for _ in range(15):
            t = time.perf_counter(); float(step(batch, 1.0)[0]["loss"].numpy()); ts.append(time.perf_counter() - t)
        rows.setdefault(str(key), []).append(statistics.median(ts))
for k, v in rows.items():
    print(k, "medians per round (ms):", [round(1000 * x, 1) for x in v], "first loss", setups[eval(k)][2])
json.dump(rows, open(sys.argv[1], "w"), indent=1)

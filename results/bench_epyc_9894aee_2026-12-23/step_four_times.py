"""The cpu preset's fp32 train step timed four times in one process (bench_train_step,
20 steps each): twice, after the ceiling, and after 30 s idle. Run from the repository root:
.venv/bin/python results/bench_epyc_9894aee_2026-12-23/step_four_times.py"""
import time
from st_monodepth.config import Config
from st_monodepth.bench.steps import bench_train_step, measure_ceiling
cfg = Config.load("cpu")
cfg.train.precision = "float32"
def run(tag):
    r = bench_train_step(cfg, 20, count_flops=False)
    print(f"{tag}: median {r['step_s']*1000:.1f} ms min {r['step_s_min']*1000:.1f} ms", flush=True)
run("first")
run("second")
c = measure_ceiling(); print("ceiling", round(c["ceiling_gflops_fp32"]), flush=True)
run("after ceiling")
time.sleep(30)
run("after 30 s idle")

"""Measuring speed and memory on this machine: the whole bench (:mod:`.suite`, ``st-bench``),
the training step and inference (:mod:`.steps`), the input pipeline (:mod:`.pipeline`,
``st-bench-data``), the export formats (:mod:`.deploy`, ``st-bench-deploy``) and A/B runs of
variants in one process (:mod:`.ab`).

The command lines in :mod:`st_monodepth.cli` only parse arguments and print. Nothing here
imports TensorFlow before a measurement needs it.
"""
from .ab import run_ab
from .deploy import VARIANTS, bench_deploy
from .pipeline import pipeline_throughput, write_fake_root
from .steps import (bench_inference, bench_step_breakdown, bench_train_step, bench_train_steps,
                    ceiling_conv, count_graph_flops, measure_ceiling, random_batch, time_in_turn)
from .suite import PRECISIONS, SIZES, format_table, machine_info, run, size_configs, summarise
from .timing import dataset_throughput, interleaved_times_ms, peak_rss_mb, timed

__all__ = ["run_ab", "VARIANTS", "bench_deploy", "pipeline_throughput", "write_fake_root",
           "bench_inference", "bench_step_breakdown", "bench_train_step", "bench_train_steps",
           "ceiling_conv", "count_graph_flops", "time_in_turn",
           "measure_ceiling", "random_batch", "PRECISIONS", "SIZES", "format_table",
           "machine_info", "run", "size_configs", "summarise", "dataset_throughput",
           "interleaved_times_ms", "peak_rss_mb", "timed"]

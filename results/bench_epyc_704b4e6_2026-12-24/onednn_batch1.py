"""One 7x7 32->32 convolution on 128x256 maps at batch 1, 2 and 4, median of 3 calls: run with
``TF_ENABLE_ONEDNN_OPTS=1`` and ``=0`` (``ONEDNN_VERBOSE=1`` names the implementation oneDNN
picked) to see why oneDNN stays off on the AVX2 EPYC.

    TF_ENABLE_ONEDNN_OPTS=1 python results/bench_epyc_704b4e6_2026-12-24/onednn_batch1.py
"""
import statistics

import tensorflow as tf

from st_monodepth.bench.timing import timed
from st_monodepth.runtime import onednn_enabled

kernel = tf.random.stateless_normal([7, 7, 32, 32], seed=[0, 1])
conv = tf.function(lambda x: tf.nn.conv2d(x, kernel, 1, "SAME"), reduce_retracing=True)
for batch in (1, 2, 4):
    x = tf.random.stateless_normal([batch, 128, 256, 32], seed=[batch, 0])
    ms = 1e3 * statistics.median(timed(lambda: conv(x).numpy(), 3, warmup=1))
    print(f"oneDNN {'on' if onednn_enabled() else 'off'}, batch {batch}: {ms:.1f} ms", flush=True)

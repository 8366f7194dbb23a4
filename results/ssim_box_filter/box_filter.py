"""Forward + backward of one 3x3 mean (SSIM's pooling) over a paper-size stereo batch,
8 x 258 x 514 x 3, in TensorFlow's graph: the shifted slices with their hand-written gradient
(``losses._box3_valid_slices``), ``avg_pool2d`` and the depthwise convolution
(``losses._box3_valid_depthwise``), timed in turn, median of 15:

    python results/ssim_box_filter/box_filter.py
"""
import json, statistics, time

import numpy as np
import tensorflow as tf

from st_monodepth import losses

n, h, w, c = 8, 256, 512, 3
x = tf.random.uniform([n, h + 2, w + 2, c], seed=1)
g = tf.random.uniform([n, h, w, c], seed=2)


def merged(box):
    return lambda p: tf.reshape(box(tf.reshape(p, [n, h + 2, (w + 2) * c]), c), [n, h, w, c])


def with_gradient(fn):
    @tf.function
    def f(p):
        with tf.GradientTape() as tape:
            tape.watch(p)
            y = fn(p)
            loss = tf.reduce_sum(y * g)
        return y, tape.gradient(loss, p)
    return f


forms = {"slices": with_gradient(merged(losses._box3_valid_slices)),
         "avg_pool2d": with_gradient(lambda p: tf.nn.avg_pool2d(p, 3, 1, "VALID")),
         "depthwise": with_gradient(merged(losses._box3_valid_depthwise))}
ref = [a.numpy() for a in forms["slices"](x)]
report = {}
for name, f in forms.items():
    out = [a.numpy() for a in f(x)]
    report[name] = {"max_abs_diff_to_slices": [float(np.abs(a - b).max()) for a, b in zip(out, ref)]}
times = {name: [] for name in forms}
for _ in range(15):
    for name, f in forms.items():
        t0 = time.perf_counter()
        [a.numpy() for a in f(x)]
        times[name].append(time.perf_counter() - t0)
for name, t in times.items():
    report[name]["forward_backward_ms"] = 1e3 * statistics.median(t)
print(json.dumps(report, indent=1))

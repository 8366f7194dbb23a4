"""One stride-2 encoder layer's forward + backward under XLA (oneDNN calls on): TensorFlow's
gradients against the input gradient on four phases. Needs stride2_phase_gradient.patch applied:

    git apply results/xla_step_profile/stride2_phase_gradient.patch
    python results/xla_step_profile/time_stride2_layer.py
"""
import time, statistics, tensorflow as tf, numpy as np
from st_monodepth.runtime import set_xla_kernels
from st_monodepth.convolutions import conv2d_stride2_phase_gradient
set_xla_kernels("auto")
res = {}
for (b, h, w, ci, co) in [(8, 32, 128, 16, 32), (8, 16, 64, 32, 64), (8, 8, 32, 64, 128)]:
    x = tf.random.normal([b, h, w, ci]); k = tf.random.normal([3, 3, ci, co]) * 0.1
    dy = tf.random.normal([b, h // 2, w // 2, co])
    def mk(phase):
        def f(x, k):
            with tf.GradientTape() as t:
                t.watch([x, k])
                y = conv2d_stride2_phase_gradient(x, k) if phase else tf.nn.conv2d(x, k, 2, "SAME")
                l = tf.reduce_sum(y * dy)
            return t.gradient(l, [x, k])
        return tf.function(f, jit_compile=True)
    fs = [mk(False), mk(True)]
    outs = [[o.numpy() for o in f(x, k)] for f in fs]
    err = [float(np.abs(a - b).max() / np.abs(a).max()) for a, b in zip(*outs)]
    ts = [[], []]
    for _ in range(20):
        for i, f in enumerate(fs):
            t0 = time.perf_counter(); [o.numpy() for o in f(x, k)]; ts[i].append(time.perf_counter() - t0)
    print((h, w, ci, co), "rel err dx, dk", err, "ms tf / phase:", [round(1e3 * statistics.median(t), 2) for t in ts])

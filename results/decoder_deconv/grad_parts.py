"""Single convolutions of the paper preset at batch 4: forward, input gradient
(Conv2DBackpropInput), filter gradient (Conv2DBackpropFilter), and the input gradient computed
with forward convolutions (``Deconv2D(formulation="forward")`` on the output gradient), median
ms of 5 calls.

    python results/decoder_deconv/grad_parts.py

Printed, not written: results/decoder_deconv/README.md has the 2026-12-23 run (AMD EPYC, AVX2).
"""
import statistics

import numpy as np
import tensorflow as tf

from st_monodepth.bench.timing import timed
from st_monodepth.layers import Deconv2D

# (input H, W, C_in, C_out, kernel, stride): encoder blocks 1-3 and the decoder's shapes.
CASES = [(256, 512, 3, 32, 7, 2), (128, 256, 32, 32, 7, 1), (128, 256, 32, 64, 5, 2),
         (64, 128, 64, 64, 5, 1), (64, 128, 64, 128, 3, 2), (32, 64, 128, 128, 3, 1),
         (128, 256, 34, 32, 5, 1), (16, 32, 256, 256, 3, 1)]
BATCH = 4


def main():
    rng = np.random.default_rng(0)
    total = {"forward": 0.0, "dx": 0.0, "dx_forward_convs": 0.0, "dK": 0.0}
    for h, w, c_in, c_out, k, s in CASES:
        x = tf.constant(rng.normal(size=(BATCH, h, w, c_in)).astype(np.float32))
        kernel = tf.constant(rng.normal(size=(k, k, c_in, c_out)).astype(np.float32) * 0.05)
        dy = tf.constant(rng.normal(size=(BATCH, h // s, w // s, c_out)).astype(np.float32))
        strides = [1, s, s, 1]
        # The conv's input gradient is the transposed conv of dy with the same kernel, which
        # Deconv2D reads as [k, k, out = C_in, in = C_out].
        deconv = Deconv2D(c_in, k, strides=s, formulation="forward", use_bias=False)
        deconv.build((None, None, None, c_out))
        deconv.kernel.assign(kernel)
        fns = {
            "forward": tf.function(lambda: tf.nn.conv2d(x, kernel, s, "SAME")),
            "dx": tf.function(lambda: tf.raw_ops.Conv2DBackpropInput(
                input_sizes=tf.shape(x), filter=kernel, out_backprop=dy, strides=strides,
                padding="SAME")),
            "dx_forward_convs": tf.function(lambda: deconv(dy)),
            "dK": tf.function(lambda: tf.raw_ops.Conv2DBackpropFilter(
                input=x, filter_sizes=tf.shape(kernel), out_backprop=dy, strides=strides,
                padding="SAME"))}
        a, b = fns["dx"]().numpy(), fns["dx_forward_convs"]().numpy()
        row = {name: statistics.median(timed(lambda f=f: f().numpy(), 5, warmup=2))
               for name, f in fns.items()}
        for name, t in row.items():
            total[name] += t
        print((h, w, c_in, c_out, k, s), {n: round(1e3 * t, 1) for n, t in row.items()},
              f"dx difference {np.abs(a - b).max() / np.abs(a).max():.1e}", flush=True)
    print("sum, ms", {n: round(1e3 * t, 1) for n, t in total.items()})


if __name__ == "__main__":
    main()

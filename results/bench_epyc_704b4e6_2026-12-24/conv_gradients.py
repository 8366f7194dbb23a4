"""Backward pass of single convolutions of the paper preset at batch 4: TensorFlow's gradient
kernels against ``layers.conv2d_forward_gradients``, median ms of 5 calls, alternating.

    python results/bench_epyc_704b4e6_2026-12-24/conv_gradients.py [--json FILE]

Each row times the forward pass, then the input and kernel gradients of ``sum(conv(x) * dy)``
both ways (stride-1 layers only: strided ones keep TensorFlow's gradients). The results in
README.md next to this file were printed by this script. Set ``TF_ENABLE_ONEDNN_OPTS`` before
running to compare with oneDNN's kernels.
"""
import argparse
import json
import statistics

import numpy as np
import tensorflow as tf

from st_monodepth.bench.timing import interleaved_times_ms
from st_monodepth.convolutions import conv2d_forward_gradients, same_padding
from st_monodepth.runtime import onednn_enabled

# (input H, W, C_in, C_out, kernel): the paper preset's stride-1 encoder and decoder shapes.
CASES = [(128, 256, 32, 32, 7), (64, 128, 64, 64, 5), (32, 64, 128, 128, 3),
         (128, 256, 34, 32, 5), (16, 32, 256, 256, 3)]
BATCH = 4


def main():
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--json")
    args = parser.parse_args()
    rng = np.random.default_rng(0)
    rows = []
    for h, w, c_in, c_out, k in CASES:
        x = tf.constant(rng.normal(size=(BATCH, h, w, c_in)).astype(np.float32))
        kernel = tf.constant(rng.normal(size=(k, k, c_in, c_out)).astype(np.float32) * 0.05)
        dy = tf.constant(rng.normal(size=(BATCH, h, w, c_out)).astype(np.float32))
        pads = [same_padding(h, k, 1), same_padding(w, k, 1)]

        def backward(conv):
            @tf.function
            def f():
                with tf.GradientTape() as tape:
                    tape.watch([x, kernel])
                    loss = tf.reduce_sum(conv(x, kernel) * dy)
                return tape.gradient(loss, [x, kernel])
            return f

        tensorflow = backward(lambda x, k: tf.nn.conv2d(x, k, 1, [[0, 0], *pads, [0, 0]]))
        forward_convs = backward(lambda x, k: conv2d_forward_gradients(x, k, pads))
        forward = tf.function(lambda: tf.nn.conv2d(x, kernel, 1, "SAME"))
        a, b = [t.numpy() for t in tensorflow()], [t.numpy() for t in forward_convs()]
        diff = max(float(np.abs(p - q).max() / np.abs(p).max()) for p, q in zip(a, b))
        run = lambda f: (lambda: [t.numpy() for t in f()])
        times = interleaved_times_ms({"forward": lambda: forward().numpy(),
                                      "backward_tensorflow": run(tensorflow),
                                      "backward_forward_convs": run(forward_convs)},
                                     repeats=5, warmup=1)
        row = {"shape": [h, w, c_in, c_out, k],
               **{name: round(statistics.median(t), 1) for name, t in times.items()},
               "max_relative_difference": diff}
        rows.append(row)
        print(json.dumps(row), flush=True)
    total = {name: round(sum(r[name] for r in rows), 1)
             for name in ("forward", "backward_tensorflow", "backward_forward_convs")}
    print("sum, ms", total, "oneDNN", onednn_enabled())
    if args.json:
        with open(args.json, "w") as f:
            json.dump({"batch": BATCH, "onednn": onednn_enabled(), "rows": rows, "sum_ms": total},
                      f, indent=1)


if __name__ == "__main__":
    main()

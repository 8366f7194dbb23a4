"""Single decoder-like stride-1 3x3 layers at the paper network's small maps (batch 1, float32,
oneDNN on), seven ways, called in turn in one process: TensorFlow's transposed convolution,
a forward convolution with the kernel flipped in every call (Deconv2D's forward form) or
stored flipped, patches times a matmul (plain and transpose_b), and the last two under XLA.

    python results/inference_small_maps/ab_small_layer.py ROUNDS
"""
import statistics, sys
import numpy as np, tensorflow as tf
from st_monodepth.bench.timing import interleaved_times_ms
rng = np.random.default_rng(0)
cases = [("8x16 512->512", 8, 16, 512, 512), ("4x8 512->512", 4, 8, 512, 512), ("16x32 512->256", 16, 32, 512, 256), ("32x64 256->128", 32, 64, 256, 128)]
calls, gfl = {}, {}
for name, h, w, ci, co in cases:
    x = tf.constant(rng.random((1, h, w, ci), dtype=np.float32))
    kt = tf.Variable(rng.standard_normal((3, 3, co, ci)).astype(np.float32) * 0.01)  # transpose layout [k,k,out,in]
    kf = tf.Variable(tf.transpose(tf.reverse(kt, [0, 1]), [0, 1, 3, 2]))            # forward layout [k,k,in,out]
    kmm = tf.Variable(tf.reshape(kf, [9 * ci, co]))
    kmmT = tf.Variable(tf.transpose(tf.reshape(kf, [9 * ci, co])))
    g = 2 * 9 * ci * co * h * w / 1e9
    f_t = tf.function(lambda x, k=kt, co=co: tf.nn.conv2d_transpose(x, k, tf.stack([1, tf.shape(x)[1], tf.shape(x)[2], co]), 1, "SAME"))
    f_f = tf.function(lambda x, k=kt: tf.nn.conv2d(x, tf.transpose(tf.reverse(k, [0, 1]), [0, 1, 3, 2]), 1, "SAME"))
    f_fv = tf.function(lambda x, k=kf: tf.nn.conv2d(x, k, 1, "SAME"))
    def patches(x, h=h, w=w):
        p = tf.pad(x, [[0, 0], [1, 1], [1, 1], [0, 0]])
        return tf.reshape(tf.concat([p[:, i:i + h, j:j + w] for i in range(3) for j in range(3)], -1), [-1, 9 * x.shape[-1]])
    f_mm = tf.function(lambda x, k=kmm: tf.matmul(patches(x), k))
    f_mmT = tf.function(lambda x, k=kmmT: tf.matmul(patches(x), k, transpose_b=True))
    f_xla = tf.function(lambda x, k=kf: tf.nn.conv2d(x, k, 1, "SAME"), jit_compile=True)
    f_xmm = tf.function(lambda x, k=kmm: tf.matmul(patches(x), k), jit_compile=True)
    ref = f_fv(x).numpy()
    for tag, f in (("transpose op", f_t), ("forward, flip per call", f_f), ("forward, stored flipped", f_fv), ("matmul", f_mm), ("matmul transpose_b", f_mmT), ("xla conv", f_xla), ("xla matmul", f_xmm)):
        out = f(x).numpy().reshape(ref.shape) if tag.startswith(("matmul", "xla m")) else f(x).numpy()
        assert np.abs(out - ref).max() < 1e-3 * np.abs(ref).max(), (name, tag)
        calls[f"{name:15s} {tag}"] = (lambda f=f, x=x: f(x).numpy()); gfl[f"{name:15s} {tag}"] = g
times = interleaved_times_ms(calls, int(sys.argv[1]))
for k, t in times.items():
    m = statistics.median(t); print(f"{k:45s} {m:6.2f} ms {gfl[k]/m*1e3:6.0f} GFLOP/s")

"""The training step and SavedModel inference, timed, and this machine's FLOP/s ceiling."""
from __future__ import annotations

import contextlib
import statistics
import time
from pathlib import Path

from .timing import interleaved_times_ms, timed

# A KITTI-like camera for the random frames and untrained exports (fractions of W and H;
# timing does not depend on them) and KITTI's stereo baseline, metres.
FAKE_INTRINSICS = (0.58, 1.92, 0.5, 0.5)
FAKE_BASELINE_M = 0.54


def fake_intrinsics(height: int, width: int) -> list[float]:
    """:data:`FAKE_INTRINSICS` in pixels of ``width`` x ``height``."""
    fx, fy, x0, y0 = FAKE_INTRINSICS
    return [fx * width, fy * height, x0 * width, y0 * height]


# --------------------------------------------------------------------------------------------
# Ceiling
# --------------------------------------------------------------------------------------------
def ceiling_conv(conv_hw: tuple[int, int] = (128, 256), conv_channels: int = 128,
                 dtype: str = "float32"):
    """The ceiling's convolution: a batch-4 3x3 conv, ``C -> C`` channels, same padding, on
    random data. Returns ``(call, gflop)``: ``call()`` runs it once and waits for the result.
    Timed between other workloads (:func:`time_in_turn`), it says how fast the machine was
    in the same minute."""
    import tensorflow as tf
    (h, w), c = conv_hw, conv_channels
    x = tf.cast(tf.random.normal([4, h, w, c]), dtype)
    k = tf.cast(tf.random.normal([3, 3, c, c]) * 0.05, dtype)
    conv = tf.function(lambda x, k: tf.reduce_sum(tf.cast(
        tf.nn.conv2d(x, k, 1, "SAME"), tf.float32)))
    return (lambda: conv(x, k).numpy()), 2 * 4 * h * w * c * c * 9 / 1e9


def measure_ceiling(matmul_n: int = 4096, conv_hw: tuple[int, int] = (128, 256),
                    conv_channels: int = 128, repeats: int = 5, probe_s: float = 0.25,
                    matmul_start: int = 512) -> dict:
    """GFLOP/s of ``[n,n] x [n,n]`` and of :func:`ceiling_conv` in float32 and bfloat16; the
    best repeat counts (the ceiling, not the mean).

    The matmul grows from ``matmul_start`` to ``matmul_n`` only while one call stays under
    ``probe_s`` seconds (``matmul_n_<dtype>`` says where it stopped): TF's emulated bf16 matmul
    runs at ~0.2 GFLOP/s on CPUs without AVX512-BF16/AMX, where a 4096² product takes ~10 min.
    """
    import tensorflow as tf
    out = {}
    mm = tf.function(lambda x: tf.reduce_sum(tf.cast(tf.matmul(x, x), tf.float32)),
                     reduce_retracing=True)
    for dtype, tag in ((tf.float32, "fp32"), (tf.bfloat16, "bf16")):
        n = min(matmul_start, matmul_n)
        while True:
            a = tf.cast(tf.random.normal([n, n], dtype=tf.float32), dtype)
            (probe,) = timed(lambda: mm(a).numpy(), 1, warmup=0)
            if probe >= probe_s or n >= matmul_n:
                break
            n = min(2 * n, matmul_n)
        t = min(timed(lambda: mm(a).numpy(), repeats, warmup=0) + [probe])
        out[f"matmul_n_{tag}"] = n
        out[f"matmul_gflops_{tag}"] = 2 * n ** 3 / t / 1e9
        conv, gflop = ceiling_conv(conv_hw, conv_channels, dtype.name)
        out[f"conv_gflops_{tag}"] = gflop / min(timed(conv, repeats))
    out["ceiling_gflops_fp32"] = max(out["matmul_gflops_fp32"], out["conv_gflops_fp32"])
    out["ceiling_gflops_bf16"] = max(out["matmul_gflops_bf16"], out["conv_gflops_bf16"])
    return out


def time_in_turn(runners: list, repeats: int, warmup: int, conv=None) -> tuple[list, list]:
    """Seconds of each call of every runner, the runners called in turn in every round
    (:func:`timing.interleaved_times_ms`), and with ``conv`` (a :func:`ceiling_conv` pair)
    that convolution's GFLOP/s in the same rounds (else ``[]``): a load burst then slows all of
    them alike, so their ratios, and each one's speed against the ceiling, stay comparable."""
    named = {i: fn for i, fn in enumerate(runners)}
    if conv is not None:
        named["conv"] = conv[0]
    times = interleaved_times_ms(named, repeats, warmup)
    conv_gflops = [conv[1] / (t / 1e3) for t in times.pop("conv")] if conv is not None else []
    return [[t / 1e3 for t in times[i]] for i in range(len(runners))], conv_gflops


# --------------------------------------------------------------------------------------------
# Training step
# --------------------------------------------------------------------------------------------
def random_batch(cfg, seed: int = 0) -> dict:
    """A batch in the pipeline's format (design.md) of random images: timing only."""
    import numpy as np
    import tensorflow as tf
    rng = np.random.default_rng(seed)
    b, f = cfg.train.batch_size, 1 + len(cfg.data.src_offsets)
    h, w = cfg.data.height, cfg.data.width
    img = lambda: tf.constant(rng.uniform(0, 1, (b, f, h, w, 3)).astype(np.float32))
    return {"left": img(), "right": img(),
            "intrinsics_gt": tf.constant(np.tile([fake_intrinsics(h, w)],
                                                 (b, 1)).astype(np.float32)),
            "baseline_m": tf.constant(np.full([b], FAKE_BASELINE_M, np.float32))}


def count_graph_flops(concrete_fn) -> int:
    """Total FLOPs tf.profiler registers for the ops of a traced function's graph (nested
    function bodies included)."""
    import tensorflow as tf
    opts = tf.compat.v1.profiler.ProfileOptionBuilder.float_operation()
    opts["output"] = "none"
    logger = tf.get_logger()
    level = logger.level
    logger.setLevel("ERROR")     # the v1 profiler's deprecation warnings are noise here
    try:
        total = 0
        graphs = [concrete_fn.graph]
        graphs += [f.graph for f in getattr(concrete_fn.graph, "_functions", {}).values()
                   if hasattr(f, "graph")]
        for g in graphs:
            total += int(tf.compat.v1.profiler.profile(graph=g, cmd="op",
                                                       options=opts).total_float_ops)
    finally:
        logger.setLevel(level)
    return total


@contextlib.contextmanager
def _model_precision(cfg):
    """Keras' global dtype policy set to ``cfg.train.precision`` while models are built and
    traced, float32 again afterwards (the next measurement starts from the default)."""
    from ..runtime import set_precision
    set_precision(cfg.train.precision)
    try:
        yield
    finally:
        set_precision("float32")


def _train_setup(cfg):
    """A freshly seeded model of ``cfg``, its train step and a random batch."""
    import keras
    import tensorflow as tf
    from ..model import build_model
    from ..training import TrainStep, make_optimizers
    keras.utils.set_random_seed(0)
    model = build_model(cfg.model, cfg.data.height, cfg.data.width, seed=0)
    step = TrainStep(model, make_optimizers(model, cfg.train), cfg, tf.distribute.get_strategy())
    return model, step, random_batch(cfg)


def bench_train_steps(cfgs: list, steps: int, warmup: int = 2, count_flops=True,
                      trace_dir: str | None = None, trace_index: int | None = None,
                      conv=None) -> tuple[list[dict], list[float]]:
    """Seconds per full training step of each of ``cfgs`` (its arch, precision, size and
    batch): every step is built and traced first, then all are timed in turn
    (:func:`time_in_turn`, with the ceiling's ``conv`` when given), so that their ratios
    compare like with like. Returns ``(rows, conv_gflops)``; each row has ``step_s`` (median),
    ``step_s_min``, ``step_s_rounds`` and, where ``count_flops`` (one bool, or one per
    config) is true, ``step_gflops``. With ``trace_dir``, 3 more steps of
    ``cfgs[trace_index]`` are traced with the TF profiler."""
    import tensorflow as tf
    from ..layers import uses_forward_gradients
    flags = count_flops if isinstance(count_flops, (list, tuple)) else [count_flops] * len(cfgs)
    rows, calls = [], []
    for cfg in cfgs:
        with _model_precision(cfg):
            model, step, batch = _train_setup(cfg)
            t0 = time.perf_counter()
            terms, _, finite = step(batch, 1.0)
            first_s = time.perf_counter() - t0

        def call(cfg=cfg, step=step, batch=batch):
            # Under its own policy, in case anything is traced again.
            with _model_precision(cfg):
                float(step(batch, 1.0)[0]["loss"].numpy())
        calls.append(call)
        rows.append({"arch": cfg.model.arch, "precision": cfg.train.precision,
                     "height": cfg.data.height, "width": cfg.data.width,
                     "batch": cfg.train.batch_size, "steps_timed": steps,
                     "first_step_s": first_s, "finite": bool(finite.numpy()),
                     "loss": float(terms["loss"].numpy()),
                     "parameters": int(sum(int(tf.size(v)) for v in model.trainable_variables)),
                     # How its stride-1 convolutions computed their gradients (layers.py).
                     "conv_gradients": ("forward"
                                        if uses_forward_gradients(cfg.model.conv_gradients)
                                        else "tensorflow")})
    times, conv_gflops = time_in_turn(calls, steps, warmup, conv)
    for row, t, cfg, flops in zip(rows, times, cfgs, flags):
        row.update({"step_s": statistics.median(t), "step_s_min": min(t), "step_s_rounds": t,
                    "samples_per_s": cfg.train.batch_size / statistics.median(t)})
        if flops:
            with _model_precision(cfg):
                row["step_gflops"] = counted_step_gflops(cfg)
    if trace_dir and trace_index is not None:
        tf.profiler.experimental.start(trace_dir)
        for _ in range(3):
            calls[trace_index]()
        tf.profiler.experimental.stop()
    return rows, conv_gflops


def bench_train_step(cfg, steps: int, warmup: int = 2, count_flops: bool = True,
                     trace_dir: str | None = None) -> dict:
    """Seconds per full training step of ``cfg`` alone (:func:`bench_train_steps`' row)."""
    rows, _ = bench_train_steps([cfg], steps, warmup, count_flops, trace_dir, trace_index=0)
    return rows[0]


def counted_step_gflops(cfg) -> float:
    """GFLOPs of one training step of ``cfg`` as tf.profiler counts them, on a step traced
    with plain convolutions (``layers.convolutions_only``), so that a formulation that
    multiplies extra zeros (column groups) is not counted as useful work."""
    from ..layers import convolutions_only
    model, step, batch = _train_setup(cfg)
    with convolutions_only(model):
        return count_graph_flops(step.concrete_function(batch)) / 1e9


def bench_step_breakdown(cfg, repeats: int) -> dict:
    """Where a training step's time goes: median seconds of the forward pass alone, forward
    plus the paper loss, forward + loss + gradients, and the whole step (the difference is
    the all-reduce bookkeeping and the Adam update), the four timed in turn."""
    import tensorflow as tf
    from .. import losses
    with _model_precision(cfg):
        model, step, batch = _train_setup(cfg)
        offsets = cfg.data.src_offsets
        # Each function returns a sum over *all* it computed: a graph returning one output
        # (or one variable's gradient) is pruned to what that needs, which had hidden the
        # decoder from "forward" and every weight gradient but the first from "backward".
        # Compiled as the step is (train.jit_compile), so that the parts add up to it.
        jit = cfg.train.jit_compile
        total = lambda tensors: tf.add_n([tf.reduce_sum(tf.cast(t, tf.float32))
                                          for t in tf.nest.flatten(tensors) if t is not None])

        @tf.function(jit_compile=jit)
        def forward(b):
            return total(model(b["left"], training=True, src_offsets=offsets))

        @tf.function(jit_compile=jit)
        def forward_loss(b):
            return losses.total_loss(b, model(b["left"], training=True, src_offsets=offsets),
                                     cfg.loss, 1.0)[0]

        @tf.function(jit_compile=jit)
        def gradients(b):
            with tf.GradientTape() as tape:
                loss = losses.total_loss(b, model(b["left"], training=True, src_offsets=offsets),
                                         cfg.loss, 1.0)[0]
            return total(tape.gradient(loss, model.trainable_variables))

        # In turn, so that a load burst does not land on one part and break the differences.
        times, _ = time_in_turn([lambda fn=fn: fn(batch).numpy()
                                 for fn in (forward, forward_loss, gradients)]
                                + [lambda: float(step(batch, 1.0)[0]["loss"].numpy())],
                                repeats, warmup=1)
        out = dict(zip(("forward_s", "forward_loss_s", "forward_loss_grad_s", "step_s"),
                       map(statistics.median, times)))
        out["loss_s"] = out["forward_loss_s"] - out["forward_s"]
        out["backward_s"] = out["forward_loss_grad_s"] - out["forward_loss_s"]
        out["update_s"] = out["step_s"] - out["forward_loss_grad_s"]
        return out


# --------------------------------------------------------------------------------------------
# Inference through the SavedModel
# --------------------------------------------------------------------------------------------
def bench_inference(cfgs: list, out_dir: Path, repeats: int,
                    conv=None) -> tuple[dict, list[float]]:
    """``depth_uint8`` on one frame and ``motion_uint8`` on one pair of the training size,
    through a SavedModel exported per config (one per precision) and loaded with plain
    ``tf.saved_model.load``; all exports are timed in turn (:func:`time_in_turn`, with the
    ceiling's ``conv`` when given). Returns ``({precision: row}, conv_gflops)``: each row has
    the median ``depth_ms`` and ``motion_ms``, ``depth_ms_rounds`` and ``depth_gflops``, the
    depth network's forward GFLOPs per frame (:func:`accounting.forward_gflops`, what the
    achieved fraction is counted from)."""
    import numpy as np
    import tensorflow as tf
    from ..accounting import forward_gflops
    from ..export import export_saved_model
    from ..model import build_model
    runners, rows = [], {}
    rng = np.random.default_rng(0)
    for cfg in cfgs:
        h, w = cfg.data.height, cfg.data.width
        folder = Path(out_dir) / f"model_{cfg.train.precision}"
        with _model_precision(cfg):
            model = build_model(cfg.model, h, w, seed=0)
            export_saved_model(model, folder, FAKE_BASELINE_M, fake_intrinsics(h, w), h, w)
        loaded = tf.saved_model.load(str(folder))
        frame = tf.constant(rng.integers(0, 256, (1, h, w, 3), dtype=np.uint8))
        frame2 = tf.constant(rng.integers(0, 256, (1, h, w, 3), dtype=np.uint8))
        depth, motion = loaded.signatures["depth_uint8"], loaded.signatures["motion_uint8"]
        runners.append(lambda depth=depth, frame=frame: depth(image=frame)["depth"].numpy())
        runners.append(lambda motion=motion, frame=frame, frame2=frame2: motion(
            image_t=frame, image_t_prime=frame2)["intrinsics"].numpy())
        rows[cfg.train.precision] = {"depth_gflops": forward_gflops(cfg.model, h, w),
                                     "height": h, "width": w, "repeats": repeats}
    times, conv_gflops = time_in_turn(runners, repeats, 2, conv)
    for i, row in enumerate(rows.values()):
        t_depth, t_motion = times[2 * i], times[2 * i + 1]
        row.update({"depth_ms": 1e3 * statistics.median(t_depth),
                    "motion_ms": 1e3 * statistics.median(t_motion),
                    "depth_ms_rounds": [1e3 * t for t in t_depth]})
    return rows, conv_gflops

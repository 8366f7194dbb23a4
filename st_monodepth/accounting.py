"""Parameter and FLOP accounting of the network, analytic and measured.

``architecture_plan`` lists every weight layer with its shapes from the config alone (no
model is built); tests check it against the built models' parameter counts and against
tf.profiler's FLOP count of the traced depth graph (``profiled_flops``).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import tensorflow as tf

from .config import ModelConfig, root_group, scaled_widths
from .networks.common import validate as _validate, validate_motion as _validate_motion
from .networks.depth import DISP_KERNEL as _DISP_KERNEL, decoder_out_widths as _decoder_out_widths
from .networks.motion import HEADS as _HEADS, HEAD_SIZES as _HEAD_SIZES, fc_heads as _fc_heads

__all__ = ["count_parameters", "LayerSpec", "architecture_plan", "motion_feature_width",
           "flops_breakdown", "forward_gflops", "profiled_flops"]


def count_parameters(model) -> dict[str, int]:
    """Trainable parameters: ``total``, ``encoder``, ``decoder`` (with the disparity layers),
    ``heads`` (the three FC groups *and* the combined arch's ``motion_code`` 1x1 conv, which
    only they read), ``motion_code`` (that conv alone, already in ``heads``; 0 without it) and
    ``pose_cnn`` (0 for ``combined``). ``total = encoder + decoder + heads + pose_cnn``.

    The heads of a ``combined`` model with ``motion_features="flatten"`` depend on the size
    the model was built for (their input is the flattened ``h_N x w_N`` bottleneck)."""
    size = lambda vs: int(sum(int(np.prod(v.shape)) for v in vs))
    groups = model.parameter_groups()
    code = size(groups.get("motion_code", []))
    counts = {"encoder": size(groups["encoder"]), "decoder": size(groups["decoder"]),
              "heads": sum(size(vs) for g, vs in groups.items()
                           if root_group(g) in _HEADS) + code, "motion_code": code,
              "pose_cnn": size(groups.get("pose_cnn", []))}
    counts["total"] = size(model.trainable_variables)
    assert counts["total"] == counts["encoder"] + counts["decoder"] + counts["heads"] \
        + counts["pose_cnn"], "a trainable variable belongs to no parameter group"
    return {"total": counts["total"], **{k: counts[k] for k in
                                          ("encoder", "decoder", "heads", "motion_code",
                                           "pose_cnn")}}


@dataclass(frozen=True)
class LayerSpec:
    """One weight layer of the plan, for analytic parameter and FLOP counts.

    ``kind`` is ``conv`` (output ``out_hw``), ``deconv`` (transposed; ``in_hw`` is its input
    grid) or ``dense``. FLOPs are 2 per multiply-add plus 1 per bias add, as tf.profiler
    counts Conv2D / Conv2DBackpropInput / MatMul / BiasAdd."""
    part: str
    name: str
    kind: str
    kernel: int
    cin: int
    cout: int
    in_hw: tuple[int, int]
    out_hw: tuple[int, int]

    @property
    def params(self) -> int:
        return self.kernel * self.kernel * self.cin * self.cout + self.cout

    @property
    def flops(self) -> int:
        taps = self.kernel * self.kernel * self.cin * self.cout
        grid = self.in_hw if self.kind == "deconv" else self.out_hw
        return 2 * taps * grid[0] * grid[1] + self.cout * self.out_hw[0] * self.out_hw[1]


def architecture_plan(cfg: ModelConfig, height: int, width: int) -> list[LayerSpec]:
    """Every weight layer with its shapes, for one image (depth) and one pair (motion).

    Mirrors the construction in st_monodepth/networks; tests check it against the built model's
    parameter count and against tf.profiler's FLOP count. Parts: ``encoder``, ``decoder``,
    ``pose_cnn`` (separate), ``motion_code`` (combined with ``motion_code_channels > 0``: the
    1x1 conv on one frame's bottleneck) and the FC groups the model runs (the intrinsics one
    only when it predicts K: ``networks.motion.fc_heads``), whose first layer reads
    ``motion_feature_width(cfg, height, width)`` features. ``intrinsics_head=per_sequence``'s
    table (4 parameters per calibration) is no layer and not in the plan."""
    _validate(cfg, height, width)
    _validate_motion(cfg)
    n = cfg.num_blocks
    widths = scaled_widths(cfg.encoder_widths, cfg.width_multiplier, n)
    kernels = cfg.encoder_kernels[:n]
    hw = [(height // 2 ** i, width // 2 ** i) for i in range(n + 1)]
    plan = []
    cin = 3
    for i in range(1, n + 1):
        c, k = widths[i - 1], kernels[i - 1]
        plan.append(LayerSpec("encoder", f"block{i}_conv_s2", "conv", k, cin, c, hw[i - 1], hw[i]))
        plan.append(LayerSpec("encoder", f"block{i}_conv_s1", "conv", k, c, c, hw[i], hw[i]))
        cin = c
    outs = _decoder_out_widths(widths)
    cin = widths[-1]
    for i in range(n, 0, -1):
        c, k = outs[i - 1], kernels[i - 1]
        plan.append(LayerSpec("decoder", f"block{i}_deconv_s1", "deconv", k, cin, c, hw[i], hw[i]))
        extra = 2 if i < cfg.num_scales else 0        # the coarser disparity passed up
        if i > 1:
            plan.append(LayerSpec("decoder", f"block{i}_unpool_deconv", "deconv", k, c + extra,
                                  c, hw[i - 1], hw[i - 1]))
        else:
            plan.append(LayerSpec("decoder", f"block{i}_deconv_s2", "deconv", k, c + extra, c,
                                  hw[i], hw[i - 1]))
        if i - 1 < cfg.num_scales:
            plan.append(LayerSpec("decoder", f"disp{i - 1}", "conv", _DISP_KERNEL, c, 2,
                                  hw[i - 1], hw[i - 1]))
        cin = c
    if cfg.arch == "separate":
        cin, size = 6, (height, width)
        for j, (c, k) in enumerate(zip(cfg.pose_cnn_widths, cfg.pose_cnn_kernels), start=1):
            out = (math.ceil(size[0] / 2), math.ceil(size[1] / 2))
            plan.append(LayerSpec("pose_cnn", f"conv{j}", "conv", k, cin, c, size, out))
            cin, size = c, out
    elif cfg.motion_code_channels > 0:
        plan.append(LayerSpec("motion_code", "motion_code", "conv", 1, widths[-1],
                              cfg.motion_code_channels, hw[n], hw[n]))
    features = motion_feature_width(cfg, height, width)
    for head in _fc_heads(cfg):
        d = features
        for j, u in enumerate(cfg.fc_units, start=1):
            plan.append(LayerSpec(head, f"fc{j}", "dense", 1, d, u, (1, 1), (1, 1)))
            d = u
        plan.append(LayerSpec(head, "out", "dense", 1, d, _HEAD_SIZES[head], (1, 1), (1, 1)))
    return plan


def motion_feature_width(cfg: ModelConfig, height: int, width: int) -> int:
    """Input width of the first layer of each FC group.

    ``combined``: the two frames' codes concatenated, ``2 * h_N * w_N * C'`` for
    ``motion_features="flatten"`` and ``2 * C'`` for ``"gap"``, with ``h_N x w_N`` the
    bottleneck grid (``H / 2^N x W / 2^N``) and ``C' = motion_code_channels`` or ``C_N`` when
    that is 0; ``motion_pair="normalized_difference"`` adds their difference (3 codes, not
    2). ``separate``: the pose CNN's last width (it is spatially averaged; neither motion
    option applies)."""
    _validate(cfg, height, width)
    _validate_motion(cfg)
    if cfg.arch == "separate":
        return int(cfg.pose_cnn_widths[-1])
    n = cfg.num_blocks
    channels = cfg.motion_code_channels or \
        scaled_widths(cfg.encoder_widths, cfg.width_multiplier, n)[-1]
    grid = (height // 2 ** n) * (width // 2 ** n) if cfg.motion_features == "flatten" else 1
    codes = 3 if cfg.motion_pair == "normalized_difference" else 2
    return codes * grid * channels


def flops_breakdown(cfg: ModelConfig, height: int, width: int) -> dict[str, float]:
    """Forward GFLOPs (multiply-adds x 2 + bias adds; activations, pooling and unpooling are
    memory-bound and left out, about 1 %): ``encoder`` and ``decoder`` per image,
    ``pose_cnn`` and ``heads`` per (t, t') pair, ``depth_per_image`` = encoder + decoder and
    ``motion_per_pair`` = what a pair adds to ``call()`` on top of its frames' depth passes
    (heads, plus the pose CNN for ``separate``; ``motion()`` alone also re-runs the encoder
    on both frames for ``combined``).

    ``heads`` includes ``motion_code``, the combined arch's 1x1 conv counted on both frames
    of the pair as ``motion()`` runs it (``call()`` runs it once per frame, F times for
    F - 1 pairs, so this slightly over-counts there: < 0.01 % of a sample)."""
    parts = {"encoder": 0, "decoder": 0, "pose_cnn": 0, "heads": 0, "motion_code": 0}
    for spec in architecture_plan(cfg, height, width):
        if spec.part == "motion_code":
            parts["motion_code"] += 2 * spec.flops          # t and t'
            parts["heads"] += 2 * spec.flops
        else:
            parts["heads" if spec.part in _HEADS else spec.part] += spec.flops
    g = {k: v / 1e9 for k, v in parts.items()}
    g["depth_per_image"] = g["encoder"] + g["decoder"]
    g["motion_per_pair"] = g["pose_cnn"] + g["heads"]
    return g


def forward_gflops(cfg: ModelConfig, height: int, width: int) -> float:
    """Forward GFLOPs of the depth network (encoder + decoder) for one image."""
    return flops_breakdown(cfg, height, width)["depth_per_image"]


def profiled_flops(model, height: int, width: int) -> dict[str, int]:
    """FLOPs of ``model.depth`` on one ``height x width`` image, per op type, as tf.profiler
    counts them on the traced graph (the independent check of ``flops_breakdown``), traced
    with plain convolutions (``layers.convolutions_only``: the layer's FLOPs, not the extra
    zeros some formulations multiply)."""
    from .layers import convolutions_only
    fn = tf.function(lambda images: model.depth(images), jit_compile=False)
    with convolutions_only(model):
        graph = fn.get_concrete_function(tf.TensorSpec([1, height, width, 3], tf.float32)).graph
    opts = tf.compat.v1.profiler.ProfileOptionBuilder.float_operation()
    opts["output"] = "none"
    logger = tf.get_logger()
    level = logger.level
    logger.setLevel("ERROR")   # the v1 profiler's own deprecation warnings are noise here
    try:
        report = tf.compat.v1.profiler.profile(graph=graph, cmd="op", options=opts)
    finally:
        logger.setLevel(level)
    counts: dict[str, int] = {}

    def walk(node):
        for child in node.children:
            counts[child.name] = counts.get(child.name, 0) + int(child.float_ops)
            walk(child)
    walk(report)
    return counts

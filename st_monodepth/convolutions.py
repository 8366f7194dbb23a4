"""Convolutions in plain TensorFlow that the layers of :mod:`st_monodepth.layers` compute with:
matmuls over patches on small maps, column groups for layers with two outputs, gradients
as forward convolutions, and the kernels of transposed convolutions as forward ones.

Convolutions on small maps
--------------------------
A convolution whose output map has at most ``MATMUL_MAX_PIXELS`` pixels per image (the
encoder's last blocks, the motion layers, the first decoder layers: 1x4 and 2x8 maps in the
cpu preset) runs as one matmul of its k x k shifted slices, concatenated along the channels,
with the kernel reshaped to ``[k k C_in, C_out]`` (``SmallMapConv2D``, and ``Deconv2D``'s
stride-1 forward form). Same multiply-adds, same variables; outputs equal to float rounding.
Why: on such maps XLA's CPU backend falls back to a naive convolution loop and transposes the
kernel for the input gradient (3-4 ms per 3x3x256x256 kernel), and TensorFlow's kernels carry
per-call overheads that dwarf the arithmetic. Forward + backward of a 3x3 256->256 conv on
8x1x4 maps took 9.2 ms as a convolution and 1.7 ms as a matmul under XLA (7.5 against 2.8 ms
without), on 8x2x8 maps 3.9 against 3.5 ms; from 4x16 on the convolution is as fast or faster
(AMD EPYC, AVX2). The choice needs static spatial sizes; a map of unknown size at trace time
(a SavedModel traced for any image size) runs the convolution. The fixed-size graphs for LiteRT
and ONNX are traced with convolutions throughout (``convolutions_only``): their converters map
convolutions to their own kernels and quantise their weights, which a matmul over patches of a
reshaped kernel escaped (the int8 LiteRT file kept those weights in float).

Convolutions with two outputs on large maps
-------------------------------------------
The disparity layers (3x3, a few channels -> 2, at full and half resolution) ran far below
the machine's speed: with so few channels the convolution kernels cannot fill a vector
register. ``SmallMapConv2D`` therefore computes a stride-1 convolution with at most
``COLUMN_GROUP_MAX_FILTERS`` outputs and ``COLUMN_GROUP_MAX_CHANNELS`` inputs on groups of
``COLUMN_GROUP`` adjacent columns (``conv2d_column_groups``): the input viewed as
``[B, H, W/4, 4 C_in]``, a kernel ``[3, 3, 4 C_in, 4 C_out]`` assembled from the layer's own
kernel and zeros. It does 4x the multiply-adds of that layer, and is still faster.
Forward + backward on 8 maps, 3x3 to 2 outputs, AMD EPYC (AVX2), median of 15:

| map, inputs | convolution, XLA | column groups, XLA | convolution, no XLA | column groups, no XLA |
|---|---|---|---|---|
| 64x256, 8 | 16.1 ms | 8.8 ms | 20.6 ms | 13.3 ms |
| 32x128, 16 | 5.6 ms | 4.5 ms | 8.3 ms | 6.7 ms |
| 16x64, 32 | 1.8 ms | 2.8 ms | 4.5 ms | 5.5 ms |

Hence the limit of 16 input channels. ``convolutions_only`` turns this off too, so the
export graphs and the FLOP counts see the plain convolution. Graphs that run oneDNN's kernels
(:func:`st_monodepth.runtime.runs_onednn_kernels`) do not use column groups either: there the plain convolution is
the faster one. On a bf16-native AMD EPYC with oneDNN on, the paper size's 256x512 16->2
layer took 26.9 against 108.5 ms forward + backward at batch 4, and one frame's forward
4.2 against 5.1 ms (``results/inference_overheads``). XLA's graphs (the cpu preset's step)
keep them.

Gradients as forward convolutions
---------------------------------
Where TensorFlow's oneDNN ops are off, its CPU kernels for a convolution's two gradients,
``Conv2DBackpropInput`` and ``Conv2DBackpropFilter``, run at a third to a half of
``Conv2D``'s speed on the paper preset's large maps (AMD EPYC, AVX2; 128x256, 32->32, 7x7,
batch 4: forward 87 ms, input gradient 237 ms, kernel gradient 361 ms). Both gradients of a
stride-1 convolution are themselves convolutions, and ``conv2d_forward_gradients`` computes
them so (a ``tf.custom_gradient``): the input gradient as the output gradient convolved with
the flipped, channel-swapped kernel (95 ms there), the kernel gradient as one "valid"
convolution of the padded input, batch and channel axes swapped, with the output gradient as
its kernel (129 ms). The values are the same up to float rounding (``tests/test_layers.py``).
``SmallMapConv2D`` (stride 1, large maps, also on column groups) and ``Deconv2D``'s forward
form (stride 1 and each stride-2 phase) use it when their ``gradients`` is "forward", or
"auto" on a machine without a GPU whose oneDNN ops are off (``model.conv_gradients``, set by
:func:`st_monodepth.layers.set_conv_gradients`).
Stride-2 convolutions keep TensorFlow's gradients: their kernel gradient as a dilated
convolution measured slower. Inference graphs never run a gradient, so they do not change.
"""
from __future__ import annotations

import numpy as np
import tensorflow as tf

# Output maps of at most this many pixels per image are convolved as one matmul (docstring).
MATMUL_MAX_PIXELS = 16
# Stride-1 convolutions with at most COLUMN_GROUP_MAX_FILTERS outputs and
# COLUMN_GROUP_MAX_CHANNELS inputs run on groups of COLUMN_GROUP columns (docstring).
COLUMN_GROUP = 4
COLUMN_GROUP_MAX_FILTERS = 2
COLUMN_GROUP_MAX_CHANNELS = 16


def same_padding(size: int, kernel_size: int, stride: int) -> list[int]:
    """``[before, after]`` zero padding of a "same" convolution along one axis (TensorFlow's
    rule: the odd pixel goes after)."""
    total = max((-(-size // stride) - 1) * stride + kernel_size - size, 0)
    return [total // 2, total - total // 2]


def conv2d_small(inputs, kernel, strides, pads, max_pixels: int = MATMUL_MAX_PIXELS,
                 forward_gradients: bool = False):
    """``tf.nn.conv2d`` with explicit zero padding, as a matmul over patches on small maps.

    ``inputs [B, H, W, C_in]``, ``kernel [kh, kw, C_in, C_out]``, ``strides (sh, sw)``,
    ``pads [[top, bottom], [left, right]]`` -> ``[B, H', W', C_out]``. When the static output
    map has at most ``max_pixels`` pixels, the kh*kw shifted (strided) slices of the padded
    input are concatenated to ``[B, H', W', kh kw C_in]`` and multiplied by the kernel reshaped
    to ``[kh kw C_in, C_out]`` (module docstring); otherwise, or with unknown sizes, it is one
    ``tf.nn.conv2d``, with ``forward_gradients`` and stride 1 :func:`conv2d_forward_gradients`.
    """
    kh, kw, c_in, c_out = kernel.shape
    (sh, sw), (ph, pw) = strides, pads
    h, w = inputs.shape[1], inputs.shape[2]
    if h is None or w is None:
        return tf.nn.conv2d(inputs, kernel, [1, sh, sw, 1], [[0, 0], ph, pw, [0, 0]])
    ho = (h + sum(ph) - kh) // sh + 1
    wo = (w + sum(pw) - kw) // sw + 1
    if ho * wo > max_pixels:
        if forward_gradients and (sh, sw) == (1, 1):
            return conv2d_forward_gradients(inputs, kernel, [ph, pw])
        return tf.nn.conv2d(inputs, kernel, [1, sh, sw, 1], [[0, 0], ph, pw, [0, 0]])
    padded = tf.pad(inputs, [[0, 0], ph, pw, [0, 0]])
    patches = tf.concat([padded[:, i:i + (ho - 1) * sh + 1:sh, j:j + (wo - 1) * sw + 1:sw]
                         for i in range(kh) for j in range(kw)], axis=-1)
    flat = tf.reshape(patches, [-1, kh * kw * c_in])
    out = tf.matmul(flat, tf.reshape(kernel, [kh * kw * c_in, c_out]))
    return tf.reshape(out, tf.stack([tf.shape(inputs)[0], ho, wo, c_out]))


def conv2d_forward_gradients(inputs, kernel, pads):
    """A stride-1 ``tf.nn.conv2d`` with explicit zero ``pads`` ``[[top, bottom], [left,
    right]]`` (each at most the kernel size - 1) whose two gradients are forward convolutions
    too (module docstring, "Gradients as forward convolutions").

    ``inputs [B, H, W, C_in]``, ``kernel [kh, kw, C_in, C_out]`` -> ``[B, H', W', C_out]``, the
    same values as ``tf.nn.conv2d``. The input gradient is the output gradient convolved with
    the kernel flipped in space and its channel axes swapped, padded ``k - 1 - pad`` on each
    side. The kernel gradient ``dK[t] = sum_i x_padded[i + t] dy[i]`` is one "valid"
    convolution in which the batch axis plays the channels: the padded input as ``[C_in, Hp,
    Wp, B]`` convolved with the output gradient as a ``[H', W', B, C_out]`` kernel gives
    ``[C_in, kh, kw, C_out]``.
    """
    (top, bottom), (left, right) = pads

    @tf.custom_gradient
    def conv(x, k):
        y = tf.nn.conv2d(x, k, 1, [[0, 0], [top, bottom], [left, right], [0, 0]])

        def grad(dy):
            kh, kw = k.shape[0], k.shape[1]
            flipped = tf.transpose(tf.reverse(k, [0, 1]), [0, 1, 3, 2])
            dx = tf.nn.conv2d(dy, flipped, 1, [[0, 0], [kh - 1 - top, kh - 1 - bottom],
                                               [kw - 1 - left, kw - 1 - right], [0, 0]])
            padded = tf.pad(x, [[0, 0], [top, bottom], [left, right], [0, 0]])
            dk = tf.nn.conv2d(tf.transpose(padded, [3, 1, 2, 0]),
                              tf.transpose(dy, [1, 2, 0, 3]), 1, "VALID")
            return dx, tf.transpose(dk, [1, 2, 0, 3])

        return y, grad

    # Tensors, not variables: a custom gradient that reads a variable must return its
    # gradient separately; the kernel's read is differentiated as a tensor instead.
    return conv(tf.convert_to_tensor(inputs), tf.convert_to_tensor(kernel))


def column_group_taps(kernel_width: int, pad_left: int, group: int) -> tuple[np.ndarray, list[int]]:
    """Which tap of a ``kernel_width``-wide row each (input group offset, input sub-column,
    output sub-column) pair uses when columns are gathered in groups of ``group``.

    Returns ``(select, pads)``: ``select [Q, group, group, kernel_width]`` float32 is 1 where
    output sub-column ``p``'s tap ``dx`` reads sub-column ``r`` of the input group ``q``
    groups away (``q`` counted from ``-pads[0]``); ``pads`` = ``[left, right]`` zero groups.
    """
    # Output sub-column p's tap dx reads input column p + dx - pad_left of its group.
    first = (0 - pad_left) // group
    last = (group - 1 + kernel_width - 1 - pad_left) // group
    select = np.zeros((last - first + 1, group, group, kernel_width), np.float32)
    for p in range(group):
        for dx in range(kernel_width):
            o = p + dx - pad_left
            select[o // group - first, o % group, p, dx] = 1.0
    return select, [-first, last]


def conv2d_column_groups(inputs, kernel, pads, group: int = COLUMN_GROUP,
                         forward_gradients: bool = False):
    """A stride-1 ``tf.nn.conv2d`` with explicit zero ``pads`` ``[[top, bottom], [left,
    right]]`` (``left + right = kw - 1``: the width is kept), computed on column groups.

    ``inputs [B, H, W, C_in]`` (W a multiple of ``group``) is viewed, for free, as
    ``[B, H, W/group, group C_in]``, and convolved with a kernel ``[kh, Q, group C_in, group
    C_out]`` made from ``kernel [kh, kw, C_in, C_out]`` and zeros (:func:`column_group_taps`)
    -> ``[B, H', W, C_out]``. The result is the convolution's, up to float rounding; the
    work is ``Q group / kw`` times larger, but a convolution with 2 outputs and a few
    inputs runs far below the machine's speed (module docstring), one with 4x both does not.
    ``forward_gradients``: the grouped convolution is :func:`conv2d_forward_gradients`.
    """
    kh, kw, c_in, c_out = kernel.shape
    (top, bottom), (left, right) = pads
    h, w = inputs.shape[1], inputs.shape[2]
    if left + right != kw - 1 or w % group:
        raise ValueError(f"column groups need a width-preserving padding and a width divisible "
                         f"by {group}, got pads {pads} for kernel width {kw} and width {w}")
    select, group_pads = column_group_taps(kw, left, group)
    grouped_kernel = tf.reshape(
        tf.einsum("qrpx,yxco->yqrcpo", tf.constant(select, kernel.dtype), kernel),
        [kh, select.shape[0], group * c_in, group * c_out])
    batch = tf.shape(inputs)[0]
    grouped = tf.reshape(inputs, [batch, h, w // group, group * c_in])
    if forward_gradients:
        out = conv2d_forward_gradients(grouped, grouped_kernel, [[top, bottom], group_pads])
    else:
        out = tf.nn.conv2d(grouped, grouped_kernel, 1, [[0, 0], [top, bottom], group_pads, [0, 0]])
    return tf.reshape(out, [batch, h + top + bottom - kh + 1, w, c_out])


def phase_taps(kernel_size: int, pad_before: int) -> tuple[list[list[int]], list[int]]:
    """The taps of a stride-2 transposed convolution along one axis, by output phase.

    With ``pad_before`` the "same" padding of the forward stride-2 convolution it transposes,
    output ``2m + r`` is ``sum_t x[m + d] * k[t]`` over the taps ``t = r + pad_before - 2d``
    inside ``[0, k)``. Returns, for r = 0 and 1, the tap indices ``t`` in increasing order of
    the input offset ``d`` (none for r = 1 when k = 1), and the first offset ``d`` (the
    padding before that phase's convolution is its negation)."""
    taps, first = [], []
    for r in (0, 1):
        ds = [d for d in range(-kernel_size, kernel_size + 1)
              if 0 <= r + pad_before - 2 * d < kernel_size]
        taps.append([r + pad_before - 2 * d for d in ds])
        first.append(ds[0] if ds else 0)
    return taps, first



def flipped_deconv_kernel(kernel):
    """A stride-1 ``Deconv2D``'s kernel ``[kh, kw, C_out, C_in]`` as the kernel of the forward
    convolution that computes it: flipped in space, ``[kh, kw, C_in, C_out]``."""
    return tf.transpose(tf.reverse(kernel, [0, 1]), [0, 1, 3, 2])

"""The depth network: encoder, SegNet-unpooling decoder, sigmoid disparities.

With block widths ``C_1..C_N`` and kernels ``k_1..k_N`` (details in docs/architecture.md):

* Encoder block i: conv ``k_i`` stride 2 ``C_{i-1} -> C_i`` + ReLU, conv ``k_i`` stride 1
  ``C_i -> C_i`` + ReLU, zero ("same") padding, as in the paper. The pooling "indices" the
  decoder needs are the 2x2 maxima of each block's stride-1 pre-activation ``q_i`` (before
  the ReLU: same maxima, but no ties among zeros), kept as a boolean mask
  (:mod:`st_monodepth.layers`). They cost one max pool and one comparison per block.
* Decoder block i (``H_i -> H_{i-1}``): transposed conv ``k_i`` stride 1 ``C_i -> C_{i-1}`` +
  ReLU, then max-unpool with the mask of ``q_{i-1}`` and a stride-1 transposed conv
  ``C_{i-1} -> C_{i-1}`` + ReLU: a stride-2 transposed conv is "insert zeros, then convolve",
  and here the zeros go everywhere except at the encoder's maxima. Block 1 has no mask at
  full resolution (its input is the image), so it ends with a plain stride-2 transposed conv
  to ``max(4, C_1 // 2)`` channels. The transposed convs are
  :class:`st_monodepth.layers.Deconv2D`: Keras' layer and weights, computed with forward
  convolutions where TensorFlow's oneDNN ops are off (same outputs, faster there).
* Disparities at ``num_scales`` scales (1, 1/2, 1/4, 1/8): 3x3 conv to 2 channels,
  ``max_disparity * sigmoid`` in float32. Each coarser disparity is concatenated
  (nearest-upsampled where needed) to the input of the layer that makes the next finer map.
"""
from __future__ import annotations

from typing import Any

import keras
import numpy as np

from ..layers import Deconv2D, MaskedUnpool, MaxPoolMask, SmallMapConv2D
from .common import LayerGroup, Seeds, he, keep

DISP_KERNEL = 3


def decoder_out_widths(widths) -> tuple[int, ...]:
    """Output width of decoder block i (index i-1): C_{i-1}, and C_1 // 2 at full resolution."""
    return (max(4, widths[0] // 2),) + tuple(widths[:-1])


class DepthEncoder(LayerGroup):
    """``num_blocks`` blocks of (conv stride 2 + ReLU, conv stride 1 + ReLU).

    ``encode(images [N, H, W, 3], with_masks=True)`` -> ``(latent, masks)``: ``latent``
    ``[N, H/2^n, W/2^n, C_n]`` and, per block i = 1..n-1, the max-pooling mask of that
    block's stride-1 pre-activation, ``[N, H/2^i, W/2^i, C_i]`` bool (empty with
    ``with_masks=False``: the motion path needs only the latent).
    """

    def __init__(self, widths, kernels, seeds: Seeds, **kwargs):
        super().__init__(**kwargs)
        self.widths, self.kernels = tuple(widths), tuple(kernels)
        strided, convs = [], []
        for i, (c, k) in enumerate(zip(self.widths, self.kernels), start=1):
            strided.append(SmallMapConv2D(
                c, k, strides=2, padding="same", activation="relu",
                kernel_initializer=he(seeds), name=f"block{i}_conv_s2"))
            # No activation here: the pre-activation is what the max-pool mask reads.
            convs.append(SmallMapConv2D(
                c, k, strides=1, padding="same", kernel_initializer=he(seeds),
                name=f"block{i}_conv_s1"))
        self.strided, self.convs = keep(self, strided), keep(self, convs)
        self.pools = keep(self, [MaxPoolMask(name=f"block{i}_maxmask")
                                 for i in range(1, len(self.widths))])
        self.relus = keep(self, [keras.layers.ReLU(name=f"block{i}_relu")
                                 for i in range(1, len(self.widths) + 1)])

    def encode(self, images, with_masks: bool = True, training=None):
        x, masks = images, []
        last = len(self.widths) - 1
        for i, (strided, conv) in enumerate(zip(self.strided, self.convs)):
            pre = conv(strided(x, training=training), training=training)
            if with_masks and i < last:
                _, mask = self.pools[i](pre)
                masks.append(mask)
            x = self.relus[i](pre)
        return x, masks


class DepthDecoder(LayerGroup):
    """Transposed-conv blocks mirroring the encoder, SegNet unpooling, sigmoid disparities.

    ``decode(latent, masks)`` with the encoder's outputs -> ``num_scales`` disparities
    ``[N, H/2^s, W/2^s, 2]`` (float32, fractions of the width in ``(0, max_disparity)``),
    finest first.
    """

    def __init__(self, widths, kernels, num_scales: int, max_disparity: float, seeds: Seeds,
                 init_disparity: float = 0.02, **kwargs):
        super().__init__(**kwargs)
        self.widths, self.kernels = tuple(widths), tuple(kernels)
        self.num_scales, self.max_disparity = int(num_scales), float(max_disparity)
        if not 0.0 < init_disparity < max_disparity:
            raise ValueError(f"model.init_disparity={init_disparity} must lie in (0, "
                             f"max_disparity={max_disparity})")
        ratio = init_disparity / max_disparity
        self.init_logit = float(np.log(ratio / (1.0 - ratio)))
        n = len(self.widths)
        self.out_widths = decoder_out_widths(self.widths)
        reduce, expand, unpools, concats, ups = [], [], [], [], []
        for i in range(n, 0, -1):                      # decoder block i: H_i -> H_{i-1}
            c_out, k = self.out_widths[i - 1], self.kernels[i - 1]
            reduce.append(Deconv2D(
                c_out, k, strides=1, padding="same", activation="relu",
                kernel_initializer=he(seeds, transposed=True), name=f"block{i}_deconv_s1"))
            if i > 1:
                unpools.append(MaskedUnpool(name=f"block{i}_unpool"))
                expand.append(Deconv2D(
                    c_out, k, strides=1, padding="same", activation="relu",
                    kernel_initializer=he(seeds, transposed=True, sparsity=0.25),
                    name=f"block{i}_unpool_deconv"))
            else:
                expand.append(Deconv2D(
                    c_out, k, strides=2, padding="same", activation="relu",
                    kernel_initializer=he(seeds, transposed=True, sparsity=0.25),
                    name=f"block{i}_deconv_s2"))
            if i < self.num_scales:                    # a coarser disparity to pass up
                # Concatenate casts the float32 disparity to the compute dtype.
                concats.append(keras.layers.Concatenate(name=f"block{i}_concat_disp{i}"))
                if i > 1:
                    ups.append(keras.layers.UpSampling2D(2, interpolation="nearest",
                                                         name=f"block{i}_disp{i}_up"))
        self.reduce, self.expand = keep(self, reduce), keep(self, expand)
        self.unpools = keep(self, unpools)
        self.concats, self.upsamples = keep(self, concats), keep(self, ups)
        # Sigmoid outputs in float32 whatever the policy: the losses need the precision. The
        # attribute is disp{s} (the checkpoint key); the layer name is free for the output.
        self.heads = keep(self, [SmallMapConv2D(
            2, DISP_KERNEL, padding="same", activation="sigmoid", dtype="float32",
            kernel_initializer=keras.initializers.GlorotUniform(seed=seeds()),
            bias_initializer=keras.initializers.Constant(self.init_logit),
            name=f"disp{s}_conv") for s in range(self.num_scales)],
            attrs=[f"disp{s}" for s in range(self.num_scales)])
        self.scales = keep(self, [keras.layers.Rescaling(self.max_disparity, dtype="float32",
                                                         name=f"disp{s}")
                                  for s in range(self.num_scales)],
                           attrs=[f"disp{s}_scale" for s in range(self.num_scales)])

    def decode(self, latent, masks, training=None):
        n = len(self.widths)
        disps: dict[int, Any] = {}
        concats, ups = iter(self.concats), iter(self.upsamples)
        y = latent                                             # at scale n
        for j, i in enumerate(range(n, 0, -1)):                # block i makes scale i-1
            u = self.reduce[j](y, training=training)
            if i > 1:
                u = self.unpools[j](u, masks[i - 2])
            coarser = disps.get(i)                             # disparity at scale i, if any
            if coarser is not None:
                # Block 1's stride-2 layer reads it at its input size, the others unpooled.
                passed = next(ups)(coarser) if i > 1 else coarser
                u = next(concats)([u, passed])
            y = self.expand[j](u, training=training)           # at scale i-1
            if i - 1 < self.num_scales:
                s = i - 1
                disps[s] = self.scales[s](self.heads[s](y, training=training))
        return [disps[s] for s in range(self.num_scales)]


def wire_depth_net(encoder: DepthEncoder, decoder: DepthDecoder, height=None, width=None,
                   name: str = "depth_net") -> keras.Model:
    """The functional depth network ``image [N, H, W, 3] -> [disp_0, ..., disp_{S-1}]`` on
    the given layers (so every model wired on them shares the weights). ``height``/``width``
    ``None`` accept any size divisible by ``2**num_blocks``."""
    image = keras.Input((height, width, 3), name="image")
    latent, masks = encoder.encode(image)
    return keras.Model(image, decoder.decode(latent, masks), name=name)

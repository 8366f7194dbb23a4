"""The network's own Keras 3 layers: SegNet-style max-pooling "indices" with the matching
max-unpooling, transposed convolutions computed with forward convolutions, convolutions on
small maps, and a gradient scale.

Unpooling
---------

The decoder unpools with the encoder's max-pooling indices. Rather than flat argmax indices
(``tf.nn.max_pool_with_argmax``) and a scatter, the indices are kept as a boolean **mask** of
the pre-pool map: ``mask = (x == up(maxpool2x2(x)))``, and unpooling places each value where
the mask of its 2x2 window is set: ``where(mask, up(values), 0)``, with ``up`` the
nearest-neighbour 2x upsampling. Only max pooling, comparisons and selects are involved, so
the same graph

* compiles with XLA (``MaxPoolWithArgmax`` has no XLA kernel on CPU or GPU),
* converts to LiteRT (TFLite) with builtin ops only and to ONNX (the argmax op is not a
  TFLite builtin; with it, the converter needs the Flex delegate),
* runs about as fast as the argmax formulation on this CPU (docs/architecture.md).

**Tie rule.** Where several elements of one 2x2 window equal its maximum exactly, *every*
one of them receives the value (the argmax formulation kept only the first in row-major
order). For continuous activations ties have probability zero; they happen where the input
is exactly flat, e.g. a saturated sky or an all-constant test image, and there the unpooled
map is simply the nearest-upsampled one. The rule is the same in training, in the SavedModel
and in every export, because they all run this graph; ``tests/test_layers.py`` checks it.

Sizes: H and W must be even (odd sizes are rejected rather than padded: a padded pool would
make the two sides disagree about which window an element belongs to).

Transposed convolutions
-----------------------
``Deconv2D`` is ``keras.layers.Conv2DTranspose`` (same kernel variable ``[k, k, out, in]``,
same bias, same initialisers, so weights and checkpoints are shared with it) whose output can
be computed with ``Conv2D`` ops (``formulation="forward"``): stride 1 as a convolution with the
kernel flipped in space and its channel axes swapped, stride 2 as four convolutions, one per
output phase (row parity x column parity), each with the kernel taps that phase sees,
interleaved by ``depth_to_space``. The result equals the transposed convolution to float
rounding and no multiply-add is added (the four phases' taps partition the k x k kernel). Why:
TensorFlow's CPU ``Conv2DBackpropInput`` kernel, which ``conv2d_transpose`` runs, is 4-5x
slower than ``Conv2D`` on the decoder's shapes when TensorFlow's oneDNN ops are off, as they
are by default on x86 CPUs without AVX512-VNNI, AVX512-BF16 or AMX (measured on an AMD EPYC
with AVX2: 27-31 against 121-131 GFLOP/s for 32->16 and 34->32 channels at 128x256, batch 1;
README "Performance"). In training both directions run anyway (a convolution's input gradient
is a ``Conv2DBackpropInput``, a transposed one's a ``Conv2D``), so mainly inference gains.
Where oneDNN is on, its transposed convolution is fast and the forward form measured slower (an
AVX-512 Xeon), so the default ``formulation="auto"`` runs TensorFlow's transposed convolution
in graphs that run oneDNN's kernels (``"transpose"``) and the forward form elsewhere. A graph
that XLA compiles (the cpu preset's training step) never runs them (``runs_onednn_kernels``):
XLA's CPU backend lowers a stride-2 transposed convolution to an input-dilated convolution,
which it computes with a slow generic loop. With the transposed form, the cpu preset's step
took 1.09-1.20x as long in float32 and 1.13x in bf16 (a bf16-native AMD EPYC with oneDNN on,
``results/xla_deconv``). The choice is made when the graph is traced: a SavedModel, LiteRT or
ONNX export carries the formulation of the process that exported it. ``model.deconv_formulation``
sets it for a whole model (:func:`set_deconv_formulation`).
The SavedModel's depth signature overrides it for the stride-1 layers: they run one forward
convolution each on a kernel the export flipped once (:func:`pre_flipped_kernels`). The forward
form's flip in every call cost about what it saved (grappler does not fold it); without it the
paper-size depth network ran 1.10x faster than on oneDNN's transposed convolution, with the
same outputs (``results/inference_small_maps``).

The convolutions these layers compute with (matmuls over patches on small maps, column groups,
gradients as forward convolutions) are in :mod:`st_monodepth.convolutions`, with why and when
each one runs.
"""
from __future__ import annotations

import contextlib

import keras
import tensorflow as tf

from .config import CONV_GRADIENTS, DECONV_FORMULATIONS
from .convolutions import (COLUMN_GROUP, COLUMN_GROUP_MAX_CHANNELS, COLUMN_GROUP_MAX_FILTERS,
                           MATMUL_MAX_PIXELS, conv2d_column_groups, conv2d_forward_gradients,
                           conv2d_small, flipped_deconv_kernel, phase_taps, same_padding)
# Called through the module, so that a test's or a script's stand-in for them is seen here.
from . import runtime


def _check_even(height, width, what: str) -> None:
    """Raise a clear error for static spatial sizes that a 2x2/2 pool cannot halve exactly."""
    bad = [f"{name}={size}" for name, size in (("height", height), ("width", width))
           if size is not None and int(size) % 2 != 0]
    if bad:
        raise ValueError(f"{what}: spatial size must be divisible by 2 for 2x2 stride-2 "
                         f"pooling, got {', '.join(bad)}")


def _assert_even_dynamic(x: tf.Tensor, what: str) -> list:
    """Run-time version of ``_check_even`` for shapes only known when the graph runs."""
    shape = tf.shape(x)
    return [tf.debugging.assert_equal(
        shape[axis] % 2, 0,
        message=f"{what}: spatial size must be divisible by 2 for 2x2 stride-2 pooling")
        for axis, static in ((1, x.shape[1]), (2, x.shape[2])) if static is None]


def upsample2(x: tf.Tensor) -> tf.Tensor:
    """Nearest-neighbour 2x upsampling of ``[B, h, w, C]`` to ``[B, 2h, 2w, C]``."""
    return tf.repeat(tf.repeat(x, 2, axis=1), 2, axis=2)


@keras.saving.register_keras_serializable(package="st_monodepth")
class MaxPoolMask(keras.layers.Layer):
    """Where the maxima of the 2x2 stride-2 windows are: the unpooling "indices".

    Input ``[B, H, W, C]`` (H, W even), any float dtype. Returns ``(pooled, mask)``:
    ``pooled`` ``[B, H/2, W/2, C]`` is the 2x2 max pool; ``mask`` ``[B, H, W, C]`` bool is
    True where an element equals the maximum of its window (all of them on ties; module
    docstring). Gradients flow to the input through ``pooled``; ``mask`` has none.
    """

    def __init__(self, **kwargs):
        # Pooling is exact in any float dtype: never cast the input to the layer's policy.
        kwargs.setdefault("autocast", False)
        super().__init__(**kwargs)

    def compute_output_spec(self, inputs):
        b, h, w, c = inputs.shape
        half = lambda n: None if n is None else n // 2
        return (keras.KerasTensor((b, half(h), half(w), c), dtype=inputs.dtype),
                keras.KerasTensor(inputs.shape, dtype="bool"))

    def call(self, inputs):
        _check_even(inputs.shape[1], inputs.shape[2], self.name)
        with tf.control_dependencies(_assert_even_dynamic(inputs, self.name)):
            pooled = tf.nn.max_pool2d(inputs, ksize=2, strides=2, padding="VALID")
        mask = tf.equal(inputs, upsample2(tf.stop_gradient(pooled)))
        return pooled, mask


@keras.saving.register_keras_serializable(package="st_monodepth")
class GradientScale(keras.layers.Layer):
    """The identity forward; the gradient that flows back through it is multiplied by
    ``scale`` (``>= 0``; 0 stops it, 1 is a plain identity).

    Computed as ``stop_gradient(x) + scale * (x - stop_gradient(x))``: the forward value is
    ``x`` exactly (``x - x`` is an exact zero), so the layer changes no output, only which
    share of a loss reaches the layers before it. Unlike scaling a whole parameter group's
    learning rate, this survives Adam's per-variable normalisation when those layers also get
    gradient by another path.
    """

    def __init__(self, scale: float = 1.0, **kwargs):
        kwargs.setdefault("autocast", False)
        super().__init__(**kwargs)
        self.scale = float(scale)
        if not self.scale >= 0.0:
            raise ValueError(f"{self.name}: the gradient scale must be >= 0, got {scale}")

    def compute_output_spec(self, inputs):
        return keras.KerasTensor(inputs.shape, dtype=inputs.dtype)

    def call(self, inputs):
        if self.scale == 1.0:
            return inputs
        held = tf.stop_gradient(inputs)
        return held + tf.cast(self.scale, inputs.dtype) * (inputs - held)

    def get_config(self):
        return {**super().get_config(), "scale": self.scale}


@keras.saving.register_keras_serializable(package="st_monodepth")
class MaskedUnpool(keras.layers.Layer):
    """Inverse of ``MaxPoolMask``: each value goes back to its window's maximum.

    ``call(values, mask)``:

    * ``values`` ``[B, h, w, C]``: what to put back (e.g. decoder features with C channels).
    * ``mask`` ``[B, 2h, 2w, C]`` bool from ``MaxPoolMask`` on the pre-pool map.

    Returns ``[B, 2h, 2w, C]`` in the values' dtype: each value at the masked position(s) of
    its 2x2 window, zeros elsewhere. The gradient w.r.t. ``values`` is the output gradient
    summed over those positions.
    """

    def __init__(self, **kwargs):
        kwargs.setdefault("autocast", False)   # keep the values' dtype as given
        super().__init__(**kwargs)

    def compute_output_spec(self, values, mask):
        b, h, w, c = values.shape
        double = lambda n: None if n is None else 2 * n
        return keras.KerasTensor((b, double(h), double(w), c), dtype=values.dtype)

    def call(self, values, mask):
        if len(values.shape) != 4 or len(mask.shape) != 4:
            raise ValueError(f"{self.name}: values and mask must be [B, h, w, C] and "
                             f"[B, 2h, 2w, C], got {values.shape} and {mask.shape}")
        for axis, name in ((1, "height"), (2, "width"), (3, "channels")):
            have, want = values.shape[axis], mask.shape[axis]
            factor = 1 if axis == 3 else 2
            if have is not None and want is not None and want != factor * have:
                raise ValueError(f"{self.name}: mask {name} {want} is not "
                                 f"{'equal to' if factor == 1 else 'twice'} the values' "
                                 f"{name} {have} (values {values.shape}, mask {mask.shape})")
        up = upsample2(values)
        return tf.where(mask, up, tf.zeros([], values.dtype))


def uses_forward_gradients(gradients: str) -> bool:
    """Whether a layer with ``gradients`` (one of ``CONV_GRADIENTS``) traces its stride-1
    convolutions with :func:`conv2d_forward_gradients` now. "auto": on a CPU-only machine
    whose TensorFlow oneDNN ops are off; never with a GPU, whose own gradient kernels were
    not measured against it (a kernel as large as the image is no GPU convolution's case)."""
    if gradients == "auto":
        return not runtime.onednn_enabled() and not tf.config.list_physical_devices("GPU")
    return gradients == "forward"


def _gradient_problems(gradients) -> list[str]:
    return ([] if gradients in CONV_GRADIENTS
            else [f"gradients={gradients!r} (one of {list(CONV_GRADIENTS)})"])


def _set_on_layers(model: keras.Layer, key: str, allowed: tuple[str, ...], value: str,
                   kinds: tuple[type, ...], attribute: str) -> None:
    """``attribute = value`` on every layer of ``model`` of one of ``kinds``, once ``value``
    is one of ``allowed`` (the config key ``key`` names it in the error)."""
    if value not in allowed:
        raise ValueError(f"{key} must be one of {list(allowed)}, got {value!r}")
    for layer in model._flatten_layers():
        if isinstance(layer, kinds):
            setattr(layer, attribute, value)


def set_conv_gradients(model: keras.Layer, gradients: str) -> None:
    """Every ``SmallMapConv2D`` and ``Deconv2D`` of ``model`` computes its stride-1
    gradients as ``gradients`` says (``model.conv_gradients``; :mod:`st_monodepth.convolutions`). Takes
    effect in graphs traced afterwards."""
    _set_on_layers(model, "model.conv_gradients", CONV_GRADIENTS, gradients,
                   (SmallMapConv2D, Deconv2D), "gradients")


def set_deconv_formulation(model: keras.Layer, formulation: str) -> None:
    """Every ``Deconv2D`` of ``model`` computes as ``formulation`` says
    (``model.deconv_formulation``; module docstring). Takes effect in graphs traced afterwards."""
    _set_on_layers(model, "model.deconv_formulation", DECONV_FORMULATIONS, formulation,
                   (Deconv2D,), "formulation")


def _reject_unsupported(layer, problems: list[str]) -> None:
    """Raise one ValueError naming the layer and everything it cannot compute: ``problems``
    plus a dilation or a channels-first layout, which neither convolution layer supports."""
    if any(r != 1 for r in layer.dilation_rate):
        problems = problems + [f"dilation_rate={layer.dilation_rate}"]
    if layer.data_format != "channels_last":
        problems = problems + [f"data_format={layer.data_format!r}"]
    if problems:
        raise ValueError(f"{layer.name}: {type(layer).__name__} does not support "
                         + ", ".join(problems))


@keras.saving.register_keras_serializable(package="st_monodepth")
class Deconv2D(keras.layers.Conv2DTranspose):
    """``keras.layers.Conv2DTranspose``, computed with forward convolutions where TensorFlow's
    own transposed convolution is the slow one (module docstring).

    Supports what the decoder uses: ``padding="same"``, square strides 1 or 2, no dilation, no
    ``output_padding``, channels last; anything else is rejected when the layer is made.
    Input ``[B, h, w, C_in]`` -> ``[B, s h, s w, filters]``. ``formulation``: one of
    :data:`DECONV_FORMULATIONS`. In the forward form, output maps of at most
    ``matmul_max_pixels`` pixels are computed as a matmul (:func:`conv2d_small`), and
    ``gradients`` (one of ``config.CONV_GRADIENTS``, :func:`uses_forward_gradients`) says how
    its stride-1 convolutions compute their gradients.
    """

    def __init__(self, filters, kernel_size, strides=1, padding="same", formulation="auto",
                 matmul_max_pixels: int = MATMUL_MAX_PIXELS, gradients: str = "auto", **kwargs):
        super().__init__(filters, kernel_size, strides=strides, padding=padding, **kwargs)
        self.formulation = formulation
        self.matmul_max_pixels = int(matmul_max_pixels)
        self.gradients = gradients
        problems = _gradient_problems(gradients)
        if formulation not in DECONV_FORMULATIONS:
            problems.append(f"formulation={formulation!r} (one of {list(DECONV_FORMULATIONS)})")
        if self.padding != "same":
            problems.append(f"padding={self.padding!r} (only 'same')")
        if len(set(self.strides)) != 1 or self.strides[0] not in (1, 2):
            problems.append(f"strides={self.strides} (only 1 or 2 on both axes)")
        if self.output_padding is not None:
            problems.append(f"output_padding={self.output_padding}")
        _reject_unsupported(self, problems)

    def _stride1_pads(self) -> list[list[int]]:
        # y[j] = sum_t x[j + p - t] k[t] with p = (k - 1) // 2 the forward conv's padding
        # before: a correlation with the flipped kernel, padded k - 1 - p before and p after.
        return [[k - 1 - (k - 1) // 2, (k - 1) // 2] for k in self.kernel_size]

    def _stride1(self, inputs, kernel):
        return conv2d_small(inputs, flipped_deconv_kernel(kernel), (1, 1), self._stride1_pads(),
                            self.matmul_max_pixels, uses_forward_gradients(self.gradients))

    def _stride1_pre_flipped(self, inputs, flipped):
        # One plain convolution on every map size; "SAME" (odd kernels: symmetric padding) is
        # the form TensorFlow fuses with the bias and activation.
        pads = self._stride1_pads()
        padding = "SAME" if all(a == b for a, b in pads) else [[0, 0], *pads, [0, 0]]
        return tf.nn.conv2d(inputs, flipped, 1, padding)

    def _stride2(self, inputs, kernel):
        (kh, kw) = self.kernel_size
        rows, row_first = phase_taps(kh, max(kh - 2, 0) // 2)
        cols, col_first = phase_taps(kw, max(kw - 2, 0) // 2)
        as_conv = tf.transpose(kernel, [0, 1, 3, 2])             # [k, k, in, out]
        phases = []
        for ry in (0, 1):
            for rx in (0, 1):
                if not rows[ry] or not cols[rx]:       # k = 1: that phase sees no tap
                    phases.append(tf.zeros(tf.concat([tf.shape(inputs)[:3], [self.filters]], 0),
                                           inputs.dtype))
                    continue
                taps = tf.gather(tf.gather(as_conv, rows[ry], axis=0), cols[rx], axis=1)
                pad_h = [-row_first[ry], len(rows[ry]) - 1 + row_first[ry]]
                pad_w = [-col_first[rx], len(cols[rx]) - 1 + col_first[rx]]
                phases.append(conv2d_small(inputs, taps, (1, 1), [pad_h, pad_w],
                                           self.matmul_max_pixels,
                                           uses_forward_gradients(self.gradients)))
        # depth_to_space reads channel block (ry * 2 + rx) into output pixel (2m+ry, 2n+rx).
        return tf.nn.depth_to_space(tf.concat(phases, axis=-1), 2)

    def get_config(self):
        return {**super().get_config(), "formulation": self.formulation,
                "matmul_max_pixels": self.matmul_max_pixels, "gradients": self.gradients}

    def uses_forward_convs(self) -> bool:
        """What ``call`` traces now: forward convolutions (True) or TensorFlow's transposed one."""
        if self.formulation == "auto":
            return not runtime.runs_onednn_kernels()
        return self.formulation == "forward"

    def call(self, inputs):
        pre_flipped = getattr(self, "pre_flipped_kernel", None)   # pre_flipped_kernels
        if pre_flipped is not None:
            y = self._stride1_pre_flipped(inputs, tf.cast(pre_flipped, inputs.dtype))
        elif not self.uses_forward_convs():
            return super().call(inputs)
        else:
            kernel = tf.cast(self.kernel, inputs.dtype)
            y = (self._stride1 if self.strides[0] == 1 else self._stride2)(inputs, kernel)
        if self.use_bias:
            y = tf.nn.bias_add(y, tf.cast(self.bias, y.dtype))
        return self.activation(y) if self.activation is not None else y


@keras.saving.register_keras_serializable(package="st_monodepth")
class SmallMapConv2D(keras.layers.Conv2D):
    """``keras.layers.Conv2D`` (same variables and options) that convolves output maps of at
    most ``matmul_max_pixels`` pixels as one matmul over patches (:func:`conv2d_small`), and
    stride-1 layers with few channels on column groups (:func:`conv2d_column_groups`; both in
    :mod:`st_monodepth.convolutions`); other maps, and maps of unknown size, run Keras' convolution.
    ``gradients`` (one of ``config.CONV_GRADIENTS``, :func:`uses_forward_gradients`) says how
    stride-1 layers on large maps compute their gradients.

    Supports ``padding`` "same" or "valid", no dilation, no groups, channels last; anything
    else is rejected when the layer is made.
    """

    def __init__(self, filters, kernel_size, matmul_max_pixels: int = MATMUL_MAX_PIXELS,
                 gradients: str = "auto", **kwargs):
        super().__init__(filters, kernel_size, **kwargs)
        self.matmul_max_pixels = int(matmul_max_pixels)
        self.gradients = gradients
        # Off inside convolutions_only (the export graphs, FLOP counts).
        self.column_groups = True
        # Keras itself rejects paddings other than "same" and "valid".
        problems = _gradient_problems(gradients)
        if self.groups != 1:
            problems.append(f"groups={self.groups}")
        _reject_unsupported(self, problems)

    def convolution_op(self, inputs, kernel):
        h, w = inputs.shape[1], inputs.shape[2]
        if h is None or w is None:
            return super().convolution_op(inputs, kernel)
        if self.padding == "same":
            pads = [same_padding(size, k, s) for size, k, s
                    in zip((h, w), self.kernel_size, self.strides)]
        else:
            pads = [[0, 0], [0, 0]]
        (kh, kw), (sh, sw) = self.kernel_size, self.strides
        out_pixels = ((h + sum(pads[0]) - kh) // sh + 1) * ((w + sum(pads[1]) - kw) // sw + 1)
        if out_pixels <= self.matmul_max_pixels:
            return conv2d_small(inputs, kernel, self.strides, pads, self.matmul_max_pixels)
        forward_gradients = uses_forward_gradients(self.gradients)
        if self._on_column_groups(inputs, kernel, pads):
            return conv2d_column_groups(inputs, kernel, pads,
                                        forward_gradients=forward_gradients)
        if forward_gradients and tuple(self.strides) == (1, 1):
            return conv2d_forward_gradients(inputs, kernel, pads)
        return super().convolution_op(inputs, kernel)         # Keras' own op

    def _on_column_groups(self, inputs, kernel, pads) -> bool:
        """Whether :func:`conv2d_column_groups` computes this call (:mod:`st_monodepth.convolutions`): not in
        graphs that run oneDNN's kernels, whose own convolution to 2 outputs is the faster."""
        kw, c_in = kernel.shape[1], kernel.shape[2]
        return (self.column_groups and not runtime.runs_onednn_kernels()
                and tuple(self.strides) == (1, 1)
                and tuple(self.dilation_rate) == (1, 1)
                and self.filters <= COLUMN_GROUP_MAX_FILTERS
                and c_in <= COLUMN_GROUP_MAX_CHANNELS
                and inputs.shape[2] % COLUMN_GROUP == 0 and sum(pads[1]) == kw - 1)

    def get_config(self):
        return {**super().get_config(), "matmul_max_pixels": self.matmul_max_pixels,
                "gradients": self.gradients}


def stride1_deconvs(model: keras.Layer) -> list:
    """``model``'s stride-1 ``Deconv2D`` layers, in a fixed order."""
    return [layer for layer in model._flatten_layers()
            if isinstance(layer, Deconv2D) and tuple(layer.strides) == (1, 1)]


@contextlib.contextmanager
def pre_flipped_kernels(model: keras.Layer, kernels: list):
    """Inside the block, ``model``'s stride-1 ``Deconv2D`` layers (:func:`stride1_deconvs`,
    in that order) trace one forward convolution on the given ``kernels``, each
    :func:`flipped_deconv_kernel` of its layer's kernel, computed once by the caller.

    For graphs whose weights do not change between calls (the SavedModel). Flipping a kernel
    in every call costs about what the forward form saves; on pre-flipped kernels the
    paper-size depth network ran 1.10-1.12x faster than on TensorFlow's transposed convolution,
    with identical outputs (results/inference_small_maps)."""
    layers = stride1_deconvs(model)
    if len(layers) != len(kernels):
        raise ValueError(f"{len(kernels)} pre-flipped kernels for {len(layers)} stride-1 "
                         "Deconv2D layers")
    for layer, kernel in zip(layers, kernels):
        want = (*layer.kernel_size, layer.kernel.shape[3], layer.kernel.shape[2])
        if tuple(kernel.shape) != want:
            raise ValueError(f"{layer.name}: pre-flipped kernel {tuple(kernel.shape)}, "
                             f"expected {want}")
    # object.__setattr__: a variable set as a layer attribute would be tracked as the layer's.
    for layer, kernel in zip(layers, kernels):
        object.__setattr__(layer, "pre_flipped_kernel", kernel)
    try:
        yield
    finally:
        for layer in layers:
            object.__setattr__(layer, "pre_flipped_kernel", None)


@contextlib.contextmanager
def convolutions_only(model: keras.Layer):
    """Inside the block, ``model``'s ``SmallMapConv2D`` and ``Deconv2D`` layers trace
    convolutions on maps of every size (no matmuls over patches, no column groups; module
    docstring)."""
    layers = [layer for layer in model._flatten_layers()
              if isinstance(layer, (SmallMapConv2D, Deconv2D))]
    saved = [(layer.matmul_max_pixels, getattr(layer, "column_groups", None))
             for layer in layers]
    for layer in layers:
        layer.matmul_max_pixels = 0
        if isinstance(layer, SmallMapConv2D):
            layer.column_groups = False
    try:
        yield
    finally:
        for layer, (pixels, groups) in zip(layers, saved):
            layer.matmul_max_pixels = pixels
            if groups is not None:
                layer.column_groups = groups

"""The paper's training loss (Chen et al., IROS 2021, eq. 3-8), as named terms.

``total_loss`` is eq. 3 summed over ``LossConfig.num_scales`` scales::

    L = Σ_s [ λ_p (l_p(I^l, Î^l) + l_p(I^r, Î^r))            stereo photometric, eq. 4
            + λ_te · w_t · l_p(I^{l,t}, Î^{l,t})              temporal photometric, eq. 4-5
            + λ_lr l_lr(D^l, D^r)                             left-right consistency, eq. 6
            + λ_r / 2^s (l_r(D^l, I^l) + l_r(D^r, I^r)) ]     edge-aware smoothness, eq. 7

Normalisation: every l_* is a mean over pixels (the paper's 1/N) and over the images it is
computed for, i.e. the stereo terms are averaged over the B·F frames of the batch (t and every
t') and the temporal term is a masked mean over the valid pixels of all B·S (t, t') pairs
pooled together (so it is an average over sources, weighted by their valid-pixel counts), or
with ``loss.temporal_invalid: unwarped`` a mean over every pixel in which an invalid one
counts at its unwarped error (:func:`temporal_term` says why). The
scales are summed, not averaged (as in monodepth), with the image pyramid built by 2x2 average
pooling (area resampling) and the intrinsics rescaled to every level with the pixel-centre
convention of :func:`geometry.scale_intrinsics`.

Conventions: SSIM uses 3x3 mean-pooled statistics on reflect-padded images, so every map has
the size of its image and can be masked pixel by pixel; photometric maps are channel-averaged.
The stereo reconstructions are not masked (as in monodepth): the strip of one view that the
other camera never saw is sampled with a replicated border and stays in the mean. The temporal
term is masked to pixels that land inside the source image in front of the camera (or, with
``unwarped``, the others keep their unwarped error).
Model outputs are cast to float32 first, so a ``mixed_bfloat16`` model can feed them directly;
degenerate outputs (disparity 0 or 1, huge poses, focal lengths <= 0) give finite values and
gradients through the clamps of :mod:`st_monodepth.geometry` and a 0.01 px focal floor.
"""
from __future__ import annotations

from typing import Mapping, get_args

import tensorflow as tf

from st_monodepth import geometry
from st_monodepth.config import LossConfig, TemporalInvalid
from st_monodepth.runtime import runs_onednn_kernels

__all__ = [
    "SSIM_C1", "SSIM_C2", "ssim", "photometric_error", "masked_mean", "image_pyramid",
    "lr_consistency", "edge_aware_smoothness", "stereo_terms", "temporal_error_map",
    "temporal_term", "total_loss", "TERM_KEYS",
]

SSIM_C1 = 0.01 ** 2
SSIM_C2 = 0.03 ** 2
TERM_KEYS = ("photometric_stereo", "temporal", "lr_consistency", "smoothness", "total")
# Focal lengths below this (pixels) are geometrically meaningless; flooring them keeps K^-1 and
# the depth finite when a randomly initialised or diverging head outputs ~0 or negative values.
_MIN_FOCAL_PX = 1e-2


# SSIM runs on images viewed as ``[N, H, W*C]`` (a free reshape of ``[N, H, W, C]``), so one
# pixel column is C consecutive elements. XLA's CPU loops vectorise over the innermost axis, and
# with C = 3 innermost the reflect padding and the shifted slices ran at a fraction of memory
# speed: the merged view made the loss's photometric error 1.8x faster forward+backward under
# XLA (62.9 -> 35.8 ms for the cpu preset's four stereo levels, AMD EPYC) and left it unchanged
# without XLA (38.3 -> 37.1 ms).


def _merge_columns(images: tf.Tensor) -> tf.Tensor:
    """``[N, H, W, C]`` -> ``[N, H, W*C]``."""
    shape = tf.shape(images)
    return tf.reshape(images, tf.stack([shape[0], shape[1], -1]))


def _box3_valid(padded, c: int):
    """Mean of the 3x3 pixel windows of ``[N, H+2, (W+2)*C]`` -> ``[N, H, W*C]``: one depthwise
    convolution in graphs that run TensorFlow's oneDNN kernels, else shifted slices
    (:func:`_box3_valid_slices`).

    oneDNN's depthwise convolution reads the map once where the slices copy it six times:
    forward + backward of one mean over a paper-size stereo batch (8 x 258 x 514 x 3) took 11.0
    against 19.1 ms for the slices and 44.2 ms for ``avg_pool2d`` (bf16-native AMD EPYC,
    float32, ``results/ssim_box_filter``), and the paper step 1.069x less time. Under XLA the
    slices stay: they were measured there, and they keep the cpu preset's rounding.
    """
    if runs_onednn_kernels():
        return _box3_valid_depthwise(padded, c)
    return _box3_valid_slices(padded, c)


def _box3_valid_depthwise(padded, c: int):
    """:func:`_box3_valid` as one ``[3, 3, C, 1]`` depthwise convolution of the map viewed as
    ``[N, H+2, W+2, C]``; autodiff's gradient is oneDNN's depthwise input gradient."""
    shape = tf.shape(padded)
    images = tf.reshape(padded, tf.stack([shape[0], shape[1], -1, c]))
    kernel = tf.fill([3, 3, c, 1], tf.constant(1.0 / 9.0, padded.dtype))
    means = tf.nn.depthwise_conv2d(images, kernel, [1, 1, 1, 1], "VALID")
    return tf.reshape(means, tf.stack([shape[0], shape[1] - 2, -1]))


def _box3_valid_slices(padded, c: int):
    """:func:`_box3_valid` as two separable sums of shifted slices (faster forward+backward
    than ``avg_pool2d``, above).

    Hand-written gradient: the adjoint of a valid 3x3 mean is the same mean over the gradient
    zero-padded by two. Autodiff would pad the upstream gradient once per slice (six
    StridedSliceGrads), and this is the most expensive part of the loss.
    """
    @tf.custom_gradient
    def box(p):
        def grad(upstream):
            return _box3_valid_sums(tf.pad(upstream, [[0, 0], [2, 2], [2 * c, 2 * c]]), c)
        return _box3_valid_sums(p, c), grad
    return box(padded)


def _box3_valid_sums(padded, c: int):
    rows = padded[:, :-2] + padded[:, 1:-1] + padded[:, 2:]
    return (rows[:, :, :-2 * c] + rows[:, :, c:-c] + rows[:, :, 2 * c:]) * (1.0 / 9.0)


def _reflect_pad1(x, c: int):
    """Reflect-pad ``[N, H, W*C]`` by one row and one pixel column on each side (the edge
    itself is not repeated, as ``tf.pad(mode="REFLECT")``) -> ``[N, H+2, (W+2)*C]``; H and W
    at least 2.

    Hand-written gradient (:func:`_fold_reflected`): autodiff of the concatenations would
    split and pad the gradient once per piece.
    """
    @tf.custom_gradient
    def pad(x):
        rows = tf.concat([x[:, 1:2], x, x[:, -2:-1]], 1)
        return (tf.concat([rows[:, :, c:2 * c], rows, rows[:, :, -2 * c:-c]], 2),
                lambda upstream: _fold_reflected(upstream, c))
    return pad(x)


def _fold_reflected(g, c: int):
    """Adjoint of :func:`_reflect_pad1`: ``[N, H+2, (W+2)*C]`` -> ``[N, H, W*C]``, each padded
    row and column added back onto the one it mirrors (row 1 and H-2, column 1 and W-2)."""
    h = tf.shape(g)[1] - 2
    rows = (g[:, 1:-1] + tf.pad(g[:, :1], [[0, 0], [1, h - 2], [0, 0]])
            + tf.pad(g[:, -1:], [[0, 0], [h - 2, 1], [0, 0]]))
    wc = tf.shape(g)[2] - 4 * c          # (W - 2) * C
    return (rows[:, :, c:-c] + tf.pad(rows[:, :, :c], [[0, 0], [0, 0], [c, wc]])
            + tf.pad(rows[:, :, -c:], [[0, 0], [0, 0], [wc, c]]))


def ssim(x, y, c1: float = SSIM_C1, c2: float = SSIM_C2) -> tf.Tensor:
    """Per-pixel SSIM of ``x, y [B, H, W, C]`` (values in [0, 1], H and W >= 2) ->
    ``[B, H, W, C]``.

    Means, variances and covariance come from 3x3 mean pooling over the images reflect-padded by
    one pixel, so the map keeps the image size (needed for the per-pixel validity mask of the
    temporal term) and border pixels see mirrored rather than zero neighbours.
    """
    x = tf.convert_to_tensor(x)
    y = tf.cast(y, x.dtype)
    shape = tf.shape(x)
    c = int(x.shape[-1])
    # Padding commutes with the products, so each image is padded once (not once per
    # statistic) and its gradient folded back once: the concatenations on the innermost axis
    # are the slowest loops of the loss under XLA. Under XLA this made the cpu preset's
    # photometric error forward+backward 1.6x faster (40.9 -> 25.8 ms, AMD EPYC; 37.9 -> 32.4
    # ms without XLA). One pooling call per statistic, on the images' own C channels:
    # concatenating them to 6 and 9 channels and splitting again made SSIM 2.2x slower
    # (strided copies on a short inner axis). Statistics of x alone are typically constants
    # (the target image), so their pools have no backward pass.
    xp, yp = _reflect_pad1(_merge_columns(x), c), _reflect_pad1(_merge_columns(y), c)
    mu_x, mu_y = _box3_valid(xp, c), _box3_valid(yp, c)
    e_xx, e_yy = _box3_valid(xp * xp, c), _box3_valid(yp * yp, c)
    e_xy = _box3_valid(xp * yp, c)
    sigma_x = e_xx - mu_x * mu_x
    sigma_y = e_yy - mu_y * mu_y
    sigma_xy = e_xy - mu_x * mu_y
    num = (2.0 * mu_x * mu_y + c1) * (2.0 * sigma_xy + c2)
    den = (mu_x * mu_x + mu_y * mu_y + c1) * (sigma_x + sigma_y + c2)
    return tf.reshape(num / den, shape)


def photometric_error(image, reconstruction, alpha: float = 0.85) -> tf.Tensor:
    """Eq. 4 per pixel: ``α (1 - SSIM)/2 + (1 - α) |I - Î|``, channel-averaged -> ``[B, H, W]``.

    ``(1 - SSIM)/2`` is not clipped: with C1, C2 > 0 the pooled moments keep SSIM in [-1, 1]
    (Cauchy-Schwarz), so a clip would only cost a full-size select in the backward pass.
    """
    image = tf.convert_to_tensor(image)
    reconstruction = tf.cast(reconstruction, image.dtype)
    dssim = 0.5 * (1.0 - ssim(image, reconstruction))
    l1 = tf.abs(image - reconstruction)
    return tf.reduce_mean(alpha * dssim + (1.0 - alpha) * l1, axis=-1)


def masked_mean(values, mask) -> tf.Tensor:
    """``Σ values·mask / max(Σ mask, 1)`` over all elements (0 when nothing is valid)."""
    values = tf.convert_to_tensor(values)
    mask = tf.cast(mask, values.dtype)
    return tf.reduce_sum(values * mask) / tf.maximum(tf.reduce_sum(mask), 1.0)


def image_pyramid(images, num_scales: int) -> list[tf.Tensor]:
    """``[N, H, W, C]`` -> ``num_scales`` levels ``[N, H/2^s, W/2^s, C]`` by 2x2 average pooling.

    Average pooling is area resampling for factor 2 (and, unlike ``resize(area)``, has an XLA
    kernel). H and W must be divisible by ``2**(num_scales-1)``.
    """
    levels = [tf.convert_to_tensor(images)]
    for _ in range(1, num_scales):
        levels.append(tf.nn.avg_pool2d(levels[-1], ksize=2, strides=2, padding="VALID"))
    return levels


def _safe_intrinsics(intr) -> tf.Tensor:
    fx, fy, x0, y0 = tf.unstack(intr, axis=-1)
    return tf.stack([tf.maximum(fx, _MIN_FOCAL_PX), tf.maximum(fy, _MIN_FOCAL_PX), x0, y0], -1)


# -- stereo (spatial) terms ------------------------------------------------------------------

def _views(disp):
    """``[N, h, w, 2]`` -> (own, other) ``[2N, h, w, 1]``: own = (D^l; D^r), other = (D^r; D^l).

    A transpose instead of channel slices: its gradient is one transpose, not a zero-filled
    full-size tensor per slice.
    """
    shape = tf.shape(disp)
    own = tf.reshape(tf.transpose(disp, [3, 0, 1, 2]), [-1, shape[1], shape[2], 1])
    other = tf.reshape(tf.transpose(tf.reverse(disp, [3]), [3, 0, 1, 2]),
                       [-1, shape[1], shape[2], 1])
    return own, other


def _stereo_shift(own, n):
    """Sampling shift (pixels) of both views stacked as (left; right): ``-d_l w`` then
    ``+d_r w``."""
    width = tf.cast(tf.shape(own)[2], own.dtype)
    sign = tf.reshape(tf.repeat(tf.constant([-1.0, 1.0], own.dtype), n), [-1, 1, 1])
    return sign * width * tf.squeeze(own, -1)


def lr_consistency(disp) -> tf.Tensor:
    """Eq. 6 for ``disp [N, h, w, 2]``: ``mean|d^l - d^r→l| + mean|d^r - d^l→r|`` (scalar),
    where ``d^r→l(x) = d^r(x - d^l w)`` and ``d^l→r(x) = d^l(x + d^r w)``."""
    disp = tf.convert_to_tensor(disp)
    own, other = _views(disp)
    other_warped = geometry.sample_horizontal(other, _stereo_shift(own, tf.shape(disp)[0]))
    return 2.0 * tf.reduce_mean(tf.abs(own - other_warped))


def edge_aware_smoothness(disp, image) -> tf.Tensor:
    """Eq. 7: ``mean|∂x d| e^{-|∂x I|} + mean|∂y d| e^{-|∂y I|}`` (scalar).

    ``disp [N, h, w, K]``, ``image [N, h, w, C]`` at the same scale. The weights use the
    channel mean of ``|∂I|`` per pixel, and forward differences (maps one pixel smaller).
    """
    disp = tf.convert_to_tensor(disp)
    image = tf.cast(image, disp.dtype)
    # Channel-planar [C, N, h, w] views: the differences run along a w-wide innermost axis
    # and the channel mean adds whole planes. On [N, h, w, 3] XLA's CPU loops reduced over a
    # 3-wide inner axis: the term's forward+backward over the cpu preset's four levels went
    # 10.0 -> 4.6 ms (AMD EPYC). For K = 1 the disparity transpose is a free reshape.
    d = tf.transpose(disp, [3, 0, 1, 2])
    i = tf.transpose(image, [3, 0, 1, 2])
    ddx = tf.abs(d[..., 1:] - d[..., :-1])
    ddy = tf.abs(d[:, :, 1:] - d[:, :, :-1])
    wx = tf.exp(-tf.reduce_mean(tf.abs(i[..., 1:] - i[..., :-1]), 0))
    wy = tf.exp(-tf.reduce_mean(tf.abs(i[:, :, 1:] - i[:, :, :-1]), 0))
    return tf.reduce_mean(ddx * wx) + tf.reduce_mean(ddy * wy)


def stereo_terms(left, right, disp, alpha: float = 0.85) -> dict[str, tf.Tensor]:
    """The three spatial terms at one scale, unweighted.

    Args:
      left, right: ``[N, h, w, 3]`` images at this scale.
      disp: ``[N, h, w, 2]`` disparities (fraction of width), channel 0 ``D^l``, 1 ``D^r``.
    Returns scalars ``photometric`` = ``l_p(I^l, Î^l) + l_p(I^r, Î^r)`` (eq. 4, ``Î^l`` from
    the right image at ``x - d_l w``, ``Î^r`` from the left at ``x + d_r w``),
    ``lr_consistency`` (eq. 6) and ``smoothness`` = ``l_r(D^l, I^l) + l_r(D^r, I^r)`` (eq. 7),
    each averaged over the N images.
    """
    left = tf.convert_to_tensor(left)
    right = tf.cast(right, left.dtype)
    return _stereo_terms_stacked(tf.concat([left, right], 0), tf.cast(disp, left.dtype), alpha)


def _stereo_terms_stacked(views, disp, alpha):
    """:func:`stereo_terms` with the images already stacked as ``views = (I^l; I^r) [2N, ...]``.

    Both directions run as one batch of 2N: the views are reconstructed from (I^r; I^l). Means
    over 2N images are half the paper's sums of the two directions, hence the factors 2.
    """
    n = tf.shape(disp)[0]
    own, other = _views(disp)
    shift = _stereo_shift(own, n)
    reconstructed = geometry.sample_horizontal(tf.roll(views, n, axis=0), shift)
    other_warped = geometry.sample_horizontal(other, shift)
    return {
        "photometric": 2.0 * tf.reduce_mean(photometric_error(views, reconstructed, alpha)),
        "lr_consistency": 2.0 * tf.reduce_mean(tf.abs(own - other_warped)),
        "smoothness": 2.0 * edge_aware_smoothness(own, views),
    }


# -- temporal term ---------------------------------------------------------------------------

def temporal_error_map(target, source, disp_l_target, rotation, translation, intrinsics,
                       baseline_m, alpha: float = 0.85, min_depth: float = 0.1,
                       max_depth: float = 200.0):
    """Photometric error of the source warped into the target (eq. 1, 4, 5), per pixel.

    Args:
      target, source: ``[N, h, w, 3]`` left images at t and t' (this scale).
      disp_l_target: ``[N, h, w]`` the network's ``D^l`` of the target at this scale.
      rotation, translation: ``[N, 3]`` axis-angle (rad) and translation (m) of ``T_src_to_t``
        (the paper's ``T_{t'->t}``, as predicted); the inverse warp uses its inverse.
      intrinsics: ``[N, 4]`` predicted ``K̂`` in pixels of *this* scale.
      baseline_m: ``[N]`` stereo baseline (m).
    Depth is the network's own: ``z = B f̂x / (d^l w)``, clamped into [min_depth, max_depth].
    Returns ``(error [N, h, w], valid [N, h, w])``.
    """
    target = tf.convert_to_tensor(target)
    dtype = target.dtype
    intr = _safe_intrinsics(tf.cast(intrinsics, dtype))
    width = tf.shape(target)[2]
    depth = geometry.disparity_to_depth(tf.cast(disp_l_target, dtype), intr[:, 0], baseline_m,
                                        width, min_depth, max_depth)
    T_src_to_t = geometry.pose_vec_to_matrix(tf.cast(rotation, dtype),
                                             tf.cast(translation, dtype))
    coords, valid = geometry.inverse_warp_coords(depth, geometry.invert_pose(T_src_to_t), intr,
                                                 min_depth, max_depth)
    warped, _ = geometry.bilinear_sample(tf.cast(source, dtype), coords)
    return photometric_error(target, warped, alpha), valid


def temporal_term(target, source, disp_l_target, rotation, translation, intrinsics, baseline_m,
                  alpha: float = 0.85, min_depth: float = 0.1, max_depth: float = 200.0,
                  invalid: str = "masked") -> tf.Tensor:
    """Temporal photometric loss at one scale (scalar) over all N pairs: :func:`temporal_error_map`
    averaged over the valid pixels (``invalid="masked"``), or over every pixel with an invalid
    one (outside the source image, behind its camera) counted at its error against the unwarped
    source (``"unwarped"``, ``loss.temporal_invalid``). Other arguments as in
    :func:`temporal_error_map`.

    The masked mean is 0 when no pixel is valid: a pose or K that throws every pixel out of
    the image silences the term at a loss below any correct warp's, with a zero gradient,
    and as pixels leave, the few valid ones weigh ever more. A run of the cpu preset went
    there (development camera narrow_dev2: x0 -8500 px, fx 5000 px and a temporal term of
    0.000 from step 800; results/temporal_validity). With ``"unwarped"`` an invalid pixel
    costs what it would without warping, a constant of the images (no gradient), so leaving
    the image never beats a warp that explains the pixel.
    """
    if invalid not in get_args(TemporalInvalid):
        raise ValueError(f"invalid must be one of {get_args(TemporalInvalid)}, got {invalid!r}")
    error, valid = temporal_error_map(target, source, disp_l_target, rotation, translation,
                                      intrinsics, baseline_m, alpha, min_depth, max_depth)
    if invalid == "masked":
        return masked_mean(error, valid)
    unwarped = tf.stop_gradient(photometric_error(target, source, alpha))
    return tf.reduce_mean(tf.where(valid > 0, error, unwarped))


# -- total -----------------------------------------------------------------------------------

def _merge_leading(x: tf.Tensor) -> tf.Tensor:
    """[B, F, ...] -> [B*F, ...]."""
    shape = tf.shape(x)
    return tf.reshape(x, tf.concat([[-1], shape[2:]], 0))


def total_loss(batch: Mapping[str, tf.Tensor], outputs: Mapping[str, object], cfg: LossConfig,
               temporal_weight=1.0):
    """Eq. 3 summed over scales; see the module docstring for the normalisation.

    Args:
      batch: ``left``, ``right`` ``[B, F, H, W, 3]``; ``baseline_m`` ``[B]`` (docs/design.md).
      outputs: ``disp`` list of ``[B, F, H/2^s, W/2^s, 2]``; ``rotation``, ``translation``
        ``[B, S, 3]`` of ``T_src_to_t``; ``intrinsics`` ``[B, S, 4]`` (pixels at H x W).
        Cast to float32 first, so a ``mixed_bfloat16`` model can be fed directly.
      cfg: loss weights and clamps; the first ``cfg.num_scales`` disparity scales are used.
      temporal_weight: extra factor on ``λ_te`` (the trainer's warm-up ramp); number or tensor.
    Returns:
      ``(loss, terms)``: the scalar loss and a dict of weighted scalars ``photometric_stereo``,
      ``temporal``, ``lr_consistency``, ``smoothness`` (each summed over scales) and ``total``.
    """
    f32 = tf.float32
    disps = [tf.cast(d, f32) for d in outputs["disp"]]
    if len(disps) < cfg.num_scales:
        raise ValueError(f"loss.num_scales={cfg.num_scales} but the model returned only "
                         f"{len(disps)} disparity scales")
    disps = disps[:cfg.num_scales]
    rotation = tf.cast(outputs["rotation"], f32)
    translation = tf.cast(outputs["translation"], f32)
    intrinsics = tf.cast(outputs["intrinsics"], f32)
    left = tf.cast(batch["left"], f32)
    right = tf.cast(batch["right"], f32)
    baseline = tf.cast(batch["baseline_m"], f32)

    shape = tf.shape(left)
    b, f, height, width = shape[0], shape[1], shape[2], shape[3]
    s_count = f - 1
    # Stereo-only batches (no source frames, S = 0 known statically) skip the temporal term;
    # the reflect padding of SSIM cannot run on an empty batch.
    has_sources = rotation.shape[1] != 0
    # Left and right of every frame share one pyramid, built once.
    pyramid = image_pyramid(tf.concat([_merge_leading(left), _merge_leading(right)], 0),
                            cfg.num_scales)

    # Temporal pairs, flattened to B*S: target repeated for each of its sources.
    rot_flat = tf.reshape(rotation, [-1, 3])
    trans_flat = tf.reshape(translation, [-1, 3])
    intr_flat = tf.reshape(intrinsics, [-1, 4])
    base_flat = tf.repeat(baseline, s_count)

    zero = tf.constant(0.0, f32)
    photo_sum, temporal_sum, lr_sum, smooth_sum = zero, zero, zero, zero
    for s, disp in enumerate(disps):
        level = pyramid[s]
        stereo = _stereo_terms_stacked(level, _merge_leading(disp), cfg.alpha)
        photo_sum += stereo["photometric"]
        lr_sum += stereo["lr_consistency"]
        smooth_sum += stereo["smoothness"] / (2.0 ** s)

        if not has_sources:
            continue
        lvl_shape = tf.shape(level)
        h_s, w_s = lvl_shape[1], lvl_shape[2]
        frames = tf.reshape(level[:b * f], [b, f, h_s, w_s, 3])
        target = tf.reshape(tf.repeat(frames[:, :1], s_count, axis=1), [-1, h_s, w_s, 3])
        source = tf.reshape(frames[:, 1:], [-1, h_s, w_s, 3])
        disp_t = tf.reshape(tf.repeat(disp[:, :1, ..., 0], s_count, axis=1), [-1, h_s, w_s])
        sx = tf.cast(w_s, f32) / tf.cast(width, f32)
        sy = tf.cast(h_s, f32) / tf.cast(height, f32)
        intr_s = geometry.scale_intrinsics(intr_flat, sx, sy)
        temporal_sum += temporal_term(target, source, disp_t, rot_flat, trans_flat, intr_s,
                                      base_flat, cfg.alpha, cfg.min_depth_m, cfg.max_depth_m,
                                      cfg.temporal_invalid)

    temporal_weight = tf.cast(temporal_weight, f32)
    terms = {
        "photometric_stereo": cfg.lambda_p * photo_sum,
        "temporal": cfg.lambda_te * temporal_weight * temporal_sum,
        "lr_consistency": cfg.lambda_lr * lr_sum,
        "smoothness": cfg.lambda_r * smooth_sum,
    }
    terms["total"] = tf.add_n([terms[k] for k in TERM_KEYS[:-1]])
    return terms["total"], terms

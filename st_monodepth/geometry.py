"""Camera geometry and image sampling as pure TensorFlow functions (no Keras state).

Conventions (binding, see docs/design.md):

* Camera frame: x right, y down, z forward, metres.
* Pixel coordinates (x, y): x is the column, y the row. Pixel centres sit at integer
  coordinates and (0, 0) is the centre of the top-left pixel, so an image of width W spans the
  continuous range [-0.5, W - 0.5] and its pixel centres [0, W - 1].
* Intrinsics are a vector ``[..., 4] = (fx, fy, x0, y0)`` in pixels of the image they refer to,
  with fx, fy > 0, zero skew and no distortion.
* A pose matrix ``T_a_to_b`` ``[..., 4, 4]`` maps points in camera a to camera b:
  ``X_b = R X_a + t``. Rotations are axis-angle vectors in radians, translations metres.
* Disparity is a fraction of the image width; ``d_px = disp * W``. ``D^l``: the left image at x
  is the right image at ``x - d_l * W``; ``D^r``: the right image at x is the left image at
  ``x + d_r * W``.

Every function keeps the dtype of its floating-point inputs. Samplers compute coordinates and
weights in float32 when given half-precision coordinates, because bfloat16 cannot even represent
the integer column indices of a 512-pixel-wide image exactly.
"""
from __future__ import annotations

import tensorflow as tf

__all__ = [
    "intrinsics_matrix", "inverse_intrinsics_matrix", "scale_intrinsics", "flip_intrinsics",
    "rotation_matrix", "pose_vec_to_matrix", "invert_pose", "compose_poses",
    "matrix_to_axis_angle", "transform_points", "pixel_grid", "backproject", "project",
    "inverse_warp_coords", "bilinear_sample", "sample_horizontal", "warp_right_to_left",
    "warp_left_to_right", "disparity_to_depth", "depth_to_disparity",
]

_HALF_TYPES = (tf.bfloat16, tf.float16)
_INSIDE_TOLERANCE_PX = 1e-3


def _float(x, dtype=None) -> tf.Tensor:
    x = tf.convert_to_tensor(x, dtype=dtype)
    if not x.dtype.is_floating:
        x = tf.cast(x, tf.float32)
    return x


# -- intrinsics ----------------------------------------------------------------------------

def intrinsics_matrix(intr) -> tf.Tensor:
    """``(fx, fy, x0, y0)`` ``[..., 4]`` (pixels) -> K ``[..., 3, 3]``."""
    intr = _float(intr)
    fx, fy, x0, y0 = tf.unstack(intr, axis=-1)
    zero, one = tf.zeros_like(fx), tf.ones_like(fx)
    rows = [tf.stack([fx, zero, x0], -1), tf.stack([zero, fy, y0], -1),
            tf.stack([zero, zero, one], -1)]
    return tf.stack(rows, axis=-2)


def inverse_intrinsics_matrix(intr) -> tf.Tensor:
    """K^-1 ``[..., 3, 3]`` in closed form from ``(fx, fy, x0, y0)`` ``[..., 4]``.

    Closed form rather than ``tf.linalg.inv``: exact, cheap, and differentiable without a
    batched LU decomposition.
    """
    intr = _float(intr)
    fx, fy, x0, y0 = tf.unstack(intr, axis=-1)
    zero, one = tf.zeros_like(fx), tf.ones_like(fx)
    rows = [tf.stack([1.0 / fx, zero, -x0 / fx], -1), tf.stack([zero, 1.0 / fy, -y0 / fy], -1),
            tf.stack([zero, zero, one], -1)]
    return tf.stack(rows, axis=-2)


def scale_intrinsics(intr, sx, sy) -> tf.Tensor:
    """Intrinsics ``[..., 4]`` of the image resized by factors (sx, sy) (new size / old size).

    Under the integer-pixel-centre convention the continuous image edge (-0.5) stays fixed while
    the pixels shrink, so ``x0' = (x0 + 0.5) * sx - 0.5`` (not ``x0 * sx``), ``fx' = fx * sx``,
    and likewise for y. This is exactly what 2x2 average pooling does (pixel i of the pooled
    image is the mean of pixels 2i and 2i + 1, whose centre is 2i + 0.5), so the loss pyramid
    uses this function with ``sx = sy = 2**-s``. sx and sy may be Python numbers or tensors that
    broadcast against ``intr[..., 0]``.
    """
    intr = _float(intr)
    sx = tf.cast(sx, intr.dtype)
    sy = tf.cast(sy, intr.dtype)
    fx, fy, x0, y0 = tf.unstack(intr, axis=-1)
    return tf.stack([fx * sx, fy * sy, (x0 + 0.5) * sx - 0.5, (y0 + 0.5) * sy - 0.5], axis=-1)


def flip_intrinsics(intr, width) -> tf.Tensor:
    """Intrinsics ``[..., 4]`` of the horizontally mirrored image of ``width`` pixels.

    Mirroring maps column x to ``W - 1 - x`` (pixel centres at integers), hence
    ``x0 -> W - 1 - x0``; fx, fy, y0 are unchanged. (The ``W - x0`` form quoted in some code
    bases belongs to the pixel-corner convention.)
    """
    intr = _float(intr)
    width = tf.cast(width, intr.dtype)
    fx, fy, x0, y0 = tf.unstack(intr, axis=-1)
    return tf.stack([fx, fy, width - 1.0 - x0, y0], axis=-1)


# -- rotations and poses ---------------------------------------------------------------------

def _skew(v: tf.Tensor) -> tf.Tensor:
    """[..., 3] -> the cross-product matrix [v]_x [..., 3, 3]."""
    x, y, z = tf.unstack(v, axis=-1)
    zero = tf.zeros_like(x)
    return tf.stack([tf.stack([zero, -z, y], -1), tf.stack([z, zero, -x], -1),
                     tf.stack([-y, x, zero], -1)], axis=-2)


def rotation_matrix(axis_angle) -> tf.Tensor:
    """Rodrigues: axis-angle ``[..., 3]`` (radians) -> rotation matrix ``[..., 3, 3]``.

    ``R = I + a [r]x + b [r]x^2`` with ``a = sin(θ)/θ`` and ``b = (1 - cos θ)/θ²``, θ = |r|.
    b is evaluated as ``(sin(θ/2)/(θ/2))² / 2``: the textbook form loses most of its digits to
    cancellation in float32 for θ around 1e-3 rad, which is exactly the size of frame-to-frame
    rotations. Below θ² = 1e-8 the Taylor series is used, and the square root only ever sees a
    safe argument so that the gradient at r = 0 is finite (it is the derivative of I + [r]x).
    Valid for any angle (huge angles simply wrap).
    """
    r = _float(axis_angle)
    theta2 = tf.reduce_sum(tf.square(r), axis=-1)[..., None, None]
    small = theta2 < 1e-8
    theta = tf.sqrt(tf.where(small, tf.ones_like(theta2), theta2))
    half = 0.5 * theta
    sinc_half = tf.sin(half) / half
    a = tf.where(small, 1.0 - theta2 / 6.0, tf.sin(theta) / theta)
    b = tf.where(small, 0.5 - theta2 / 24.0, 0.5 * tf.square(sinc_half))
    eye = tf.eye(3, dtype=r.dtype)
    # [r]x² = r rᵀ - θ² I, cheaper and exactly symmetric compared with a matmul of skews.
    skew_sq = r[..., :, None] * r[..., None, :] - theta2 * eye
    return eye + a * _skew(r) + b * skew_sq


def pose_vec_to_matrix(rotation, translation) -> tf.Tensor:
    """Axis-angle ``[..., 3]`` (rad) and translation ``[..., 3]`` (m) -> T ``[..., 4, 4]``."""
    rotation = _float(rotation)
    translation = tf.cast(translation, rotation.dtype)
    rot = rotation_matrix(rotation)
    top = tf.concat([rot, translation[..., :, None]], axis=-1)          # [..., 3, 4]
    bottom = tf.broadcast_to(tf.constant([0.0, 0.0, 0.0, 1.0], rotation.dtype),
                             tf.concat([tf.shape(top)[:-2], [1, 4]], 0))
    return tf.concat([top, bottom], axis=-2)


def invert_pose(T) -> tf.Tensor:
    """Inverse of a rigid transform ``[..., 4, 4]``: ``[Rᵀ, -Rᵀ t]`` (no general inverse)."""
    T = _float(T)
    rot_t = tf.linalg.matrix_transpose(T[..., :3, :3])
    t_inv = -tf.linalg.matvec(rot_t, T[..., :3, 3])
    top = tf.concat([rot_t, t_inv[..., :, None]], axis=-1)
    return tf.concat([top, T[..., 3:, :]], axis=-2)


def compose_poses(T_b_to_c, T_a_to_b) -> tf.Tensor:
    """``T_a_to_c = T_b_to_c @ T_a_to_b`` (``[..., 4, 4]``)."""
    return tf.linalg.matmul(_float(T_b_to_c), _float(T_a_to_b))


def matrix_to_axis_angle(R) -> tf.Tensor:
    """Rotation matrix ``[..., 3, 3]`` -> axis-angle ``[..., 3]`` (radians, angle in [0, π]).

    Goes through the unit quaternion with Shepperd's choice of the largest component, which
    stays accurate near θ = 0 and θ = π where the ``acos(trace)`` / skew-part formulas break
    down. Meant for tests and evaluation; it is not used in the loss.
    """
    R = _float(R)
    r00, r01, r02 = R[..., 0, 0], R[..., 0, 1], R[..., 0, 2]
    r10, r11, r12 = R[..., 1, 0], R[..., 1, 1], R[..., 1, 2]
    r20, r21, r22 = R[..., 2, 0], R[..., 2, 1], R[..., 2, 2]
    trace = r00 + r11 + r22
    eps = tf.constant(1e-12, R.dtype)

    def half_sqrt(v):
        return 0.5 * tf.sqrt(tf.maximum(v, eps))

    w0 = half_sqrt(1.0 + trace)
    x1 = half_sqrt(1.0 + r00 - r11 - r22)
    y2 = half_sqrt(1.0 - r00 + r11 - r22)
    z3 = half_sqrt(1.0 - r00 - r11 + r22)
    candidates = tf.stack([  # each row (w, x, y, z), [..., 4, 4]
        tf.stack([w0, (r21 - r12) / (4 * w0), (r02 - r20) / (4 * w0), (r10 - r01) / (4 * w0)], -1),
        tf.stack([(r21 - r12) / (4 * x1), x1, (r01 + r10) / (4 * x1), (r02 + r20) / (4 * x1)], -1),
        tf.stack([(r02 - r20) / (4 * y2), (r01 + r10) / (4 * y2), y2, (r12 + r21) / (4 * y2)], -1),
        tf.stack([(r10 - r01) / (4 * z3), (r02 + r20) / (4 * z3), (r12 + r21) / (4 * z3), z3], -1),
    ], axis=-2)
    choice = tf.argmax(tf.stack([trace, r00, r11, r22], -1), axis=-1)
    q = tf.reduce_sum(tf.one_hot(choice, 4, dtype=R.dtype)[..., None] * candidates, axis=-2)
    q = tf.where(q[..., :1] < 0, -q, q)      # w >= 0 picks the angle in [0, π]
    w, v = q[..., 0], q[..., 1:]
    norm_v = tf.norm(v, axis=-1)
    small = norm_v < 1e-7
    safe_norm = tf.where(small, tf.ones_like(norm_v), norm_v)
    factor = tf.where(small, 2.0 / tf.maximum(w, eps), 2.0 * tf.atan2(norm_v, w) / safe_norm)
    return v * factor[..., None]


# -- projection ------------------------------------------------------------------------------

def pixel_grid(height, width, dtype=tf.float32) -> tf.Tensor:
    """Pixel-centre coordinates ``[H, W, 2]`` as (x, y) = (column, row)."""
    xs = tf.range(width, dtype=dtype)
    ys = tf.range(height, dtype=dtype)
    gx, gy = tf.meshgrid(xs, ys, indexing="xy")
    return tf.stack([gx, gy], axis=-1)


def _per_batch(intr: tf.Tensor):
    """Split [B, 4] intrinsics into four [B, 1, 1] tensors for broadcasting over [B, H, W]."""
    fx, fy, x0, y0 = tf.unstack(intr[:, None, None, :], axis=-1)
    return fx, fy, x0, y0


def backproject(depth, intr) -> tf.Tensor:
    """Lift every pixel to 3-D: depth ``[B, H, W]`` (m, camera z) and intrinsics ``[B, 4]``
    -> points ``[B, H, W, 3]`` in the camera frame (m): ``X = z K^-1 (x, y, 1)ᵀ``."""
    depth = _float(depth)
    intr = tf.cast(intr, depth.dtype)
    shape = tf.shape(depth)
    grid = pixel_grid(shape[1], shape[2], depth.dtype)
    fx, fy, x0, y0 = _per_batch(intr)
    x = (grid[None, :, :, 0] - x0) / fx * depth
    y = (grid[None, :, :, 1] - y0) / fy * depth
    return tf.stack([x, y, depth], axis=-1)


def project(points, intr, min_depth=1e-3):
    """Pinhole projection of camera-frame points ``[B, H, W, 3]`` (m) with intrinsics ``[B, 4]``.

    Returns ``(pixels [B, H, W, 2], z [B, H, W])``. The division uses ``max(z, min_depth)`` so
    points at or behind the camera give large but finite pixels; z itself is returned unclamped
    so callers can tell those points apart (``z > min_depth``).
    """
    points = _float(points)
    intr = tf.cast(intr, points.dtype)
    x, y, z = tf.unstack(points, axis=-1)
    z_safe = tf.maximum(z, tf.cast(min_depth, points.dtype))
    fx, fy, x0, y0 = _per_batch(intr)
    return tf.stack([fx * x / z_safe + x0, fy * y / z_safe + y0], axis=-1), z


def transform_points(T, points) -> tf.Tensor:
    """Apply ``T [B, 4, 4]`` to points ``[B, H, W, 3]`` -> ``[B, H, W, 3]`` (``R X + t``)."""
    points = _float(points)
    T = tf.cast(T, points.dtype)
    shape = tf.shape(points)
    flat = tf.reshape(points, [shape[0], -1, 3])
    # One batched [HW, 3] x [3, 3] matmul per image rather than a broadcast over [B, H, W, 3, 3].
    out = tf.linalg.matmul(flat, T[:, :3, :3], transpose_b=True) + T[:, None, :3, 3]
    return tf.reshape(out, shape)


def inverse_warp_coords(depth_t, T_t_to_src, intr, min_depth=0.1, max_depth=200.0):
    """Where each target pixel lands in the source image (eq. 1 of the paper as an inverse warp).

    ``z_s p_s = K R K^-1 z_t p_t + K t`` with ``(R, t)`` of ``T_t_to_src``: every target pixel
    p_t with its depth z_t is lifted, moved into the source camera and projected.

    Args:
      depth_t: ``[B, H, W]`` target depth (m); clamped into ``[min_depth, max_depth]``.
      T_t_to_src: ``[B, 4, 4]`` target-to-source pose.
      intr: ``[B, 4]`` intrinsics (pixels of this image size), shared by both frames.
    Returns:
      ``coords [B, H, W, 2]`` source pixel coordinates (x, y), clamped to
      ``[-2W, 3W] x [-2H, 3H]`` and with non-finite values replaced by -1, and
      ``valid [B, H, W]`` (float 0/1): inside ``[0, W-1] x [0, H-1]`` (give or take 1e-3 px of
      round-off), in front of the source camera (``z_s > min_depth``) and finite.
    """
    depth_t = _float(depth_t)
    dtype = depth_t.dtype
    intr = tf.cast(intr, dtype)
    depth = tf.clip_by_value(depth_t, tf.cast(min_depth, dtype), tf.cast(max_depth, dtype))
    points_src = transform_points(T_t_to_src, backproject(depth, intr))
    pixels, z_src = project(points_src, intr, min_depth)
    shape = tf.shape(depth)
    w = tf.cast(shape[2], dtype)
    h = tf.cast(shape[1], dtype)
    finite = tf.reduce_all(tf.math.is_finite(pixels), axis=-1) & tf.math.is_finite(z_src)
    # The clamp keeps the sampler's floor/int casts far from overflow while still leaving every
    # clamped point outside the image (so it stays invalid and replicate-padded).
    lo = tf.stack([-2.0 * w, -2.0 * h])
    hi = tf.stack([3.0 * w, 3.0 * h])
    coords = tf.clip_by_value(tf.where(finite[..., None], pixels, -tf.ones_like(pixels)), lo, hi)
    x, y = coords[..., 0], coords[..., 1]
    # A hair of tolerance so that round-off does not randomly drop the border pixels of an
    # (almost) identity warp; the sampler clamps such points onto the border pixel anyway.
    tol = tf.cast(_INSIDE_TOLERANCE_PX, dtype)
    inside = (x >= -tol) & (x <= w - 1.0 + tol) & (y >= -tol) & (y <= h - 1.0 + tol)
    valid = inside & (z_src > tf.cast(min_depth, dtype)) & finite
    return coords, tf.cast(valid, dtype)


# -- sampling --------------------------------------------------------------------------------

def _coord_dtype(x: tf.Tensor) -> tf.Tensor:
    return tf.cast(x, tf.float32) if x.dtype in _HALF_TYPES else x


def bilinear_sample(image, coords):
    """Bilinear lookup of ``image [B, H, W, C]`` at pixel coordinates ``coords [B, h, w, 2]``.

    (x, y) follow the integer-pixel-centre convention, so ``coords == pixel_grid`` reproduces
    the image exactly (unlike ``align_corners=False`` samplers). Gather-based (four taps on the
    per-image flattened index ``y*W + x``), so it works for any batch size and dynamic shapes and
    is differentiable w.r.t. both the image and the coordinates. The output may have a different
    size (h, w) from the image.

    Edge handling: coordinates are clamped to ``[0, W-1] x [0, H-1]`` before interpolation,
    i.e. replicate-border (``cv2.BORDER_REPLICATE``); outside the image the gradient w.r.t. the
    coordinates is zero, which is why callers should also mask with ``valid``.

    Returns ``(sampled [B, h, w, C] in image dtype, valid [B, h, w] float)`` where valid marks
    coordinates inside ``[0, W-1] x [0, H-1]``.
    """
    image = _float(image)
    coords = _coord_dtype(_float(coords))
    cdtype = coords.dtype
    shape = tf.shape(image)
    batch, height, width, channels = shape[0], shape[1], shape[2], shape[3]
    w_max = tf.cast(width - 1, cdtype)
    h_max = tf.cast(height - 1, cdtype)
    x, y = coords[..., 0], coords[..., 1]
    valid = (x >= 0.0) & (x <= w_max) & (y >= 0.0) & (y <= h_max)
    x = tf.clip_by_value(x, 0.0, w_max)
    y = tf.clip_by_value(y, 0.0, h_max)
    x0f = tf.stop_gradient(tf.floor(x))
    y0f = tf.stop_gradient(tf.floor(y))
    wx = (x - x0f)[..., None]
    wy = (y - y0f)[..., None]
    # NaN coordinates survive the float clamp and cast to INT_MIN, which the CPU gather
    # rejects; clamped indices give a NaN sample instead (through the weights), so a
    # non-finite batch reaches the trainer's NaN guard rather than crashing the step.
    x0 = tf.clip_by_value(tf.cast(x0f, tf.int32), 0, width - 1)
    y0 = tf.clip_by_value(tf.cast(y0f, tf.int32), 0, height - 1)
    # At the last column/row the weight of the second tap is exactly 0, so clamping it is exact.
    x1 = tf.minimum(x0 + 1, width - 1)
    y1 = tf.minimum(y0 + 1, height - 1)
    flat = tf.reshape(image, [batch, height * width, channels])
    row0 = y0 * width
    row1 = y1 * width

    # Four separate per-image gathers (batch_dims=1) measured ~2x faster in the backward pass
    # than one gather on a flattened b*H*W index or a single stacked gather.
    def tap(index):
        return tf.gather(flat, tf.reshape(index, [batch, -1]), batch_dims=1)

    out_shape = tf.concat([tf.shape(x), [channels]], 0)
    t00, t01, t10, t11 = (tf.reshape(tap(i), out_shape)
                          for i in (row0 + x0, row0 + x1, row1 + x0, row1 + x1))
    wx = tf.cast(wx, image.dtype)
    wy = tf.cast(wy, image.dtype)
    top = t00 + wx * (t01 - t00)
    bottom = t10 + wx * (t11 - t10)
    return top + wy * (bottom - top), tf.cast(valid, cdtype)


def sample_horizontal(image, shift_px):
    """1-D linear interpolation along rows: ``out(x, y) = image(x + shift_px(x, y), y)``.

    ``image [B, H, W, C]``, ``shift_px [B, H, W]`` (pixels) -> ``[B, H, W, C]``. Rows are exact
    (rectified stereo). Border: replicate the edge column (the sample position is clamped to
    ``[0, W-1]``), so samples that leave the image copy the edge pixel rather than fading to
    black, and their gradient w.r.t. the shift is zero.
    """
    image = _float(image)
    shift = _coord_dtype(_float(shift_px))
    cdtype = shift.dtype
    shape = tf.shape(image)
    width = shape[2]
    x = tf.range(width, dtype=cdtype)[None, None, :] + shift
    x = tf.clip_by_value(x, 0.0, tf.cast(width - 1, cdtype))
    x0f = tf.stop_gradient(tf.floor(x))
    wx = tf.cast((x - x0f)[..., None], image.dtype)
    x0 = tf.clip_by_value(tf.cast(x0f, tf.int32), 0, width - 1)    # NaN-safe (see above)
    x1 = tf.minimum(x0 + 1, width - 1)
    # Per-row gathers (batch_dims=2): rows stay exact and the backward pass is much cheaper
    # than a scatter into a flattened image.
    t0 = tf.gather(image, x0, batch_dims=2)
    t1 = tf.gather(image, x1, batch_dims=2)
    return t0 + wx * (t1 - t0)


def _squeeze_channel(disp: tf.Tensor) -> tf.Tensor:
    if disp.shape.rank == 4:
        disp = disp[..., 0]
    return disp


def warp_right_to_left(right, disp_l):
    """Synthesise the left view: ``left_est(x) = right(x - d_l * W)``.

    ``right [B, H, W, C]``, ``disp_l [B, H, W]`` (or ``[B, H, W, 1]``, fraction of width).
    """
    right = _float(right)
    disp_l = _squeeze_channel(_float(disp_l))
    width = tf.cast(tf.shape(right)[2], disp_l.dtype)
    return sample_horizontal(right, -disp_l * width)


def warp_left_to_right(left, disp_r):
    """Synthesise the right view: ``right_est(x) = left(x + d_r * W)`` (shapes as above)."""
    left = _float(left)
    disp_r = _squeeze_channel(_float(disp_r))
    width = tf.cast(tf.shape(left)[2], disp_r.dtype)
    return sample_horizontal(left, disp_r * width)


# -- disparity <-> depth ---------------------------------------------------------------------

def _broadcast_per_item(v, like: tf.Tensor) -> tf.Tensor:
    """A scalar or a [B] vector -> [B, 1, ..., 1] matching ``like``'s rank."""
    v = tf.cast(v, like.dtype)
    if v.shape.rank == 0:
        return v
    return tf.reshape(v, tf.concat([[-1], tf.ones([tf.rank(like) - 1], tf.int32)], 0))


def disparity_to_depth(disp_fraction, fx_px, baseline_m, width, min_depth=0.1, max_depth=200.0):
    """Depth (m) ``z = B fx / (disp W)``, clamped into ``[min_depth, max_depth]``.

    Args:
      disp_fraction: ``[B, ...]`` disparity as a fraction of the image width.
      fx_px: ``[B]`` or scalar focal length in pixels of an image ``width`` pixels wide.
      baseline_m: ``[B]`` or scalar stereo baseline, metres.
      width: image width in pixels (Python number or scalar tensor).
    The pixel disparity is floored at 1e-6 px so that zero/negative disparities (or garbage
    network outputs) give ``max_depth`` with zero gradient rather than inf/NaN.
    """
    disp = _float(disp_fraction)
    fx = _broadcast_per_item(fx_px, disp)
    baseline = _broadcast_per_item(baseline_m, disp)
    d_px = tf.maximum(disp * tf.cast(width, disp.dtype), tf.cast(1e-6, disp.dtype))
    depth = baseline * fx / d_px
    return tf.clip_by_value(depth, tf.cast(min_depth, disp.dtype), tf.cast(max_depth, disp.dtype))


def depth_to_disparity(depth, fx_px, baseline_m, width, min_depth=1e-3):
    """Inverse of :func:`disparity_to_depth`: ``disp = B fx / (z W)`` as a fraction of width.

    ``depth [B, ...]`` (m) is floored at ``min_depth``; fx_px and baseline_m as above.
    """
    depth = _float(depth)
    fx = _broadcast_per_item(fx_px, depth)
    baseline = _broadcast_per_item(baseline_m, depth)
    z = tf.maximum(depth, tf.cast(min_depth, depth.dtype))
    return baseline * fx / (z * tf.cast(width, depth.dtype))

"""Camera geometry and samplers against NumPy / OpenCV references and an analytic rendering."""
from __future__ import annotations

import cv2
import numpy as np
import tensorflow as tf

from st_monodepth import geometry as g

RNG_SEED = 1234


# -- a tiny analytic renderer (shared with test_losses) ---------------------------------------

GROUND_Y = 1.5                                   # ground plane 1.5 m below the camera (y down)
WALL_NORMAL = np.array([0.3, 0.0, -1.0]) / np.linalg.norm([0.3, 0.0, -1.0])
WALL_POINT = np.array([0.0, 0.0, 9.0])           # slanted wall ~9 m ahead, covering the horizon


def _texture(a: np.ndarray, b: np.ndarray, wavelengths: tuple[float, float]) -> np.ndarray:
    """Smooth RGB texture of plane coordinates (a, b) in metres, values inside [0.1, 0.9]."""
    la, lb = wavelengths
    out = []
    for k, phase in enumerate((0.0, 1.3, 2.6)):
        v = (0.5 + 0.17 * np.sin(2 * np.pi * a / la + phase) * np.cos(2 * np.pi * b / lb - phase)
             + 0.1 * np.sin(2 * np.pi * (a / (1.7 * la) + b / (1.3 * lb)) + 2 * phase)
             + 0.05 * np.cos(2 * np.pi * (a / (0.8 * la) - b / (2.1 * lb)) + k))
        out.append(v)
    return np.stack(out, axis=-1)


def rotation_y(angle: float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def render_scene(intr, height: int, width: int, R_wc=np.eye(3), centre=np.zeros(3),
                 ground: bool = True, wall_normal=WALL_NORMAL, wall_point=WALL_POINT,
                 texture_scale: float = 1.0):
    """Ray-cast a textured ground plane and a (slanted) wall; world frame = reference camera.

    ``R_wc`` rotates camera directions into the world, ``centre`` is the camera centre (m);
    ``texture_scale`` stretches the texture wavelengths (larger = smoother).
    Returns ``(image [H, W, 3] float32, depth [H, W] float32)``, depth = camera z of the hit of
    each pixel-centre ray. The scene is occlusion-free for nearby viewpoints: the wall hides
    only ground behind it, which no camera near the origin can see.
    """
    fx, fy, x0, y0 = intr
    xs, ys = np.meshgrid(np.arange(width, dtype=np.float64), np.arange(height, dtype=np.float64))
    d_cam = np.stack([(xs - x0) / fx, (ys - y0) / fy, np.ones_like(xs)], -1)   # z = 1
    d_world = d_cam @ np.asarray(R_wc, np.float64).T
    centre = np.asarray(centre, np.float64)
    n = np.asarray(wall_normal, np.float64)
    t_wall = (n @ np.asarray(wall_point) - n @ centre) / (d_world @ n)
    t_wall = np.where(t_wall > 0, t_wall, np.inf)
    t_ground = (GROUND_Y - centre[1]) / np.where(d_world[..., 1] > 1e-9, d_world[..., 1], np.nan)
    t_ground = np.where(np.isfinite(t_ground) & (t_ground > 0) & ground, t_ground, np.inf)
    hit_ground = t_ground < t_wall
    t = np.where(hit_ground, t_ground, t_wall)
    assert np.all(np.isfinite(t)), "every ray must hit the scene"
    p = centre + t[..., None] * d_world
    tangent = np.cross(n, [0.0, 1.0, 0.0])
    tangent /= np.linalg.norm(tangent)
    wall_rgb = _texture(p @ tangent, p[..., 1], (1.6 * texture_scale, 1.3 * texture_scale))
    # The ground is seen at grazing angles: long wavelengths along z keep it below Nyquist.
    ground_rgb = _texture(p[..., 0], p[..., 2], (1.5 * texture_scale, 5.0 * texture_scale))
    image = np.where(hit_ground[..., None], ground_rgb, wall_rgb)
    return image.astype(np.float32), t.astype(np.float32)      # t is camera z since d_cam.z = 1


def relative_pose(R_ws: np.ndarray, centre_s: np.ndarray) -> np.ndarray:
    """T_t_to_src (4x4) for a target camera at the world origin and a source camera with
    rotation R_ws (camera-to-world) and centre ``centre_s``: ``X_s = R_wsᵀ (X_t - C_s)``."""
    T = np.eye(4)
    T[:3, :3] = R_ws.T
    T[:3, 3] = -R_ws.T @ centre_s
    return T


# -- intrinsics --------------------------------------------------------------------------------

def _random_intrinsics(rng, n, width=128, height=64):
    return np.stack([rng.uniform(0.4, 1.0, n) * width, rng.uniform(0.8, 2.0, n) * height,
                     rng.uniform(0.4, 0.6, n) * width, rng.uniform(0.4, 0.6, n) * height],
                    -1).astype(np.float32)


def test_intrinsics_matrix_and_closed_form_inverse():
    rng = np.random.default_rng(RNG_SEED)
    intr = _random_intrinsics(rng, 5)
    K = g.intrinsics_matrix(intr).numpy()
    K_inv = g.inverse_intrinsics_matrix(intr).numpy()
    assert K.shape == (5, 3, 3)
    np.testing.assert_allclose(K[:, 0, 0], intr[:, 0])
    np.testing.assert_allclose(K[:, 1, 2], intr[:, 3])
    np.testing.assert_allclose(K[:, 2], np.tile([0, 0, 1], (5, 1)))
    np.testing.assert_allclose(K_inv, np.linalg.inv(K.astype(np.float64)), rtol=1e-5, atol=1e-7)
    np.testing.assert_allclose(K @ K_inv, np.tile(np.eye(3), (5, 1, 1)), atol=1e-5)
    # Arbitrary leading dimensions.
    assert g.intrinsics_matrix(intr.reshape(5, 1, 4)).shape == (5, 1, 3, 3)


def test_scale_intrinsics_pixel_centre_convention():
    intr = np.array([[100.0, 90.0, 63.2, 31.7]], np.float32)
    half = g.scale_intrinsics(intr, 0.5, 0.5).numpy()[0]
    np.testing.assert_allclose(half, [50.0, 45.0, (63.2 + 0.5) / 2 - 0.5, (31.7 + 0.5) / 2 - 0.5],
                               rtol=1e-6)
    # Projections move exactly as pixel centres do: u' = (u + 0.5) s - 0.5.
    point = np.array([[[[0.7, -0.3, 4.0]]]], np.float32)
    u_full, _ = g.project(point, intr)
    u_half, _ = g.project(point, half[None])
    np.testing.assert_allclose(u_half.numpy(), (u_full.numpy() + 0.5) * 0.5 - 0.5, rtol=1e-6)
    back = g.scale_intrinsics(g.scale_intrinsics(intr, 0.25, 0.5), 4.0, 2.0)
    np.testing.assert_allclose(back.numpy(), intr, rtol=1e-6)


def test_scale_intrinsics_matches_average_pooling():
    """Rendering at half size with the scaled K reproduces the 2x2-pooled full render; the
    naive ``x0 * s`` scaling is off by a quarter pixel and does measurably worse."""
    h, w = 48, 96
    intr = np.array([0.6 * w, 0.6 * w, 0.47 * w, 0.44 * h])
    full, _ = render_scene(intr, h, w)
    pooled = full.reshape(h // 2, 2, w // 2, 2, 3).mean(axis=(1, 3))
    exact = g.scale_intrinsics(intr[None].astype(np.float32), 0.5, 0.5).numpy()[0]
    naive = np.array([intr[0] / 2, intr[1] / 2, intr[2] / 2, intr[3] / 2])
    err_exact = np.abs(render_scene(exact.astype(np.float64), h // 2, w // 2)[0] - pooled).mean()
    err_naive = np.abs(render_scene(naive, h // 2, w // 2)[0] - pooled).mean()
    assert err_exact < 0.5 * err_naive, (err_exact, err_naive)


def test_flip_intrinsics():
    w = 128
    intr = np.array([[100.0, 90.0, 60.3, 31.7]], np.float32)
    flipped = g.flip_intrinsics(intr, w)
    np.testing.assert_allclose(flipped.numpy(), [[100.0, 90.0, w - 1 - 60.3, 31.7]], rtol=1e-6)
    point = np.array([[[[0.7, -0.3, 4.0]]]], np.float32)
    mirrored = point * np.array([-1.0, 1.0, 1.0], np.float32)
    uv, _ = g.project(point, intr)
    uv_m, _ = g.project(mirrored, flipped)
    np.testing.assert_allclose(uv_m.numpy()[..., 0], w - 1 - uv.numpy()[..., 0], rtol=1e-6)
    np.testing.assert_allclose(uv_m.numpy()[..., 1], uv.numpy()[..., 1], rtol=1e-6)
    np.testing.assert_allclose(g.flip_intrinsics(flipped, w).numpy(), intr, rtol=1e-6)


# -- rotations and poses ---------------------------------------------------------------------

def _axis_angles(rng):
    axes = rng.normal(size=(9, 3))
    axes /= np.linalg.norm(axes, axis=1, keepdims=True)
    angles = np.array([0.0, 1e-9, 1e-5, 1e-3, 0.05, 0.5, 2.0, 3.1, 10.0])
    return axes * angles[:, None]


def test_rotation_matrix_matches_cv2_rodrigues():
    rng = np.random.default_rng(RNG_SEED)
    r = _axis_angles(rng)
    R = g.rotation_matrix(r.astype(np.float32)).numpy()
    for i in range(len(r)):
        R_ref = cv2.Rodrigues(r[i])[0]
        np.testing.assert_allclose(R[i], R_ref, atol=3e-6)
        # Small-angle accuracy of the rotation itself (R - I), not only of R.
        scale = max(np.linalg.norm(r[i]), 1e-12)
        if scale < 0.1:
            np.testing.assert_allclose((R[i] - np.eye(3)) / scale, (R_ref - np.eye(3)) / scale,
                                       atol=2e-3 if scale < 1e-6 else 2e-4)
    np.testing.assert_allclose(np.linalg.det(R.astype(np.float64)), 1.0, atol=1e-5)


def test_rotation_float64_exact_and_gradient_finite_at_zero():
    rng = np.random.default_rng(RNG_SEED)
    r = _axis_angles(rng)
    R = g.rotation_matrix(r).numpy()
    for i in range(len(r)):
        np.testing.assert_allclose(R[i], cv2.Rodrigues(r[i])[0], atol=1e-12)
    weights = tf.constant(rng.normal(size=(3, 3)))
    zero = tf.zeros([3], tf.float64)
    with tf.GradientTape() as tape:
        tape.watch(zero)
        value = tf.reduce_sum(g.rotation_matrix(zero) * weights)
    grad = tape.gradient(value, zero).numpy()

    def skew(v):
        return np.array([[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0]])

    # At r = 0, R = I + [r]x to first order, so d/dr_k sum(W * R) = sum(W * [e_k]x).
    expected = [np.sum(weights.numpy() * skew(np.eye(3)[k])) for k in range(3)]
    np.testing.assert_allclose(grad, expected, atol=1e-12)


def test_matrix_to_axis_angle_round_trip():
    rng = np.random.default_rng(RNG_SEED)
    r = _axis_angles(rng)[:-1]                      # angles up to 3.1 rad (10 rad wraps)
    back = g.matrix_to_axis_angle(g.rotation_matrix(r)).numpy()
    np.testing.assert_allclose(back, r, atol=1e-8)
    # Near pi the axis sign is ambiguous: compare rotations instead of vectors.
    near_pi = np.array([[0.0, np.pi - 1e-6, 0.0], [np.pi / np.sqrt(2), np.pi / np.sqrt(2), 0.0]])
    R = g.rotation_matrix(near_pi)
    np.testing.assert_allclose(g.rotation_matrix(g.matrix_to_axis_angle(R)).numpy(), R.numpy(),
                               atol=1e-7)
    r32 = g.matrix_to_axis_angle(g.rotation_matrix(r.astype(np.float32))).numpy()
    np.testing.assert_allclose(r32, r, atol=2e-6)


def test_pose_inverse_and_composition():
    rng = np.random.default_rng(RNG_SEED)
    rot_a, rot_b = rng.normal(size=(2, 4, 3)) * 0.5
    t_a, t_b = rng.normal(size=(2, 4, 3)) * 3.0
    T_ab = g.pose_vec_to_matrix(rot_a, t_a)
    T_bc = g.pose_vec_to_matrix(rot_b, t_b)
    np.testing.assert_allclose(g.invert_pose(T_ab).numpy(), np.linalg.inv(T_ab.numpy()), atol=1e-12)
    np.testing.assert_allclose(g.compose_poses(g.invert_pose(T_ab), T_ab).numpy(),
                               np.tile(np.eye(4), (4, 1, 1)), atol=1e-12)
    T_ac = g.compose_poses(T_bc, T_ab).numpy()
    x_a = rng.normal(size=(4, 3))
    x_b = np.einsum("bij,bj->bi", T_ab.numpy()[:, :3, :3], x_a) + t_a
    x_c = np.einsum("bij,bj->bi", T_bc.numpy()[:, :3, :3], x_b) + t_b
    np.testing.assert_allclose(np.einsum("bij,bj->bi", T_ac[:, :3, :3], x_a) + T_ac[:, :3, 3], x_c,
                               atol=1e-10)
    np.testing.assert_allclose(T_ab.numpy()[:, 3], np.tile([0, 0, 0, 1], (4, 1)))


# -- projection ------------------------------------------------------------------------------

def test_project_backproject_identity():
    rng = np.random.default_rng(RNG_SEED)
    depth = rng.uniform(0.5, 80.0, size=(3, 8, 12)).astype(np.float32)
    intr = _random_intrinsics(rng, 3, width=12, height=8)
    points = g.backproject(depth, intr)
    pixels, z = g.project(points, intr)
    grid = np.broadcast_to(g.pixel_grid(8, 12).numpy(), (3, 8, 12, 2))
    np.testing.assert_allclose(pixels.numpy(), grid, atol=2e-4)
    np.testing.assert_allclose(z.numpy(), depth, rtol=1e-6)
    assert g.pixel_grid(2, 3).numpy().tolist() == [[[0, 0], [1, 0], [2, 0]],
                                                   [[0, 1], [1, 1], [2, 1]]]


def test_inverse_warp_identity_and_garbage_inputs():
    rng = np.random.default_rng(RNG_SEED)
    b, h, w = 2, 6, 10
    intr = _random_intrinsics(rng, b, width=w, height=h)
    depth = rng.uniform(1.0, 50.0, size=(b, h, w)).astype(np.float32)
    coords, valid = g.inverse_warp_coords(depth, tf.eye(4, batch_shape=[b]), intr, 0.1, 200.0)
    np.testing.assert_allclose(coords.numpy(), np.broadcast_to(g.pixel_grid(h, w), coords.shape),
                               atol=1e-3)
    assert valid.numpy().min() == 1.0
    # Garbage: negative / zero / huge depths, absurd poses, a principal point far away.
    depth = rng.normal(size=(b, h, w)).astype(np.float32) * 1e6
    T = g.pose_vec_to_matrix(rng.normal(size=(b, 3)).astype(np.float32) * 1e3,
                             rng.normal(size=(b, 3)).astype(np.float32) * 1e4)
    bad_intr = intr * np.array([1e-6, 1e4, -1e5, 1e5], np.float32)
    coords, valid = g.inverse_warp_coords(depth, T, bad_intr, 0.1, 200.0)
    assert np.all(np.isfinite(coords.numpy())) and np.all(np.isfinite(valid.numpy()))
    assert np.abs(coords.numpy()[..., 0]).max() <= 3 * w
    # Behind the camera is invalid: a pose that turns the camera around.
    T_back = g.pose_vec_to_matrix(np.tile([[0.0, np.pi, 0.0]], (b, 1)).astype(np.float32),
                                  np.zeros((b, 3), np.float32))
    _, valid = g.inverse_warp_coords(np.full((b, h, w), 5.0, np.float32), T_back, intr)
    assert valid.numpy().max() == 0.0


# -- samplers --------------------------------------------------------------------------------

def _numpy_bilinear(image, coords):
    """Exact float64 reference with replicate border."""
    b, h, w, _ = image.shape
    x = np.clip(coords[..., 0], 0, w - 1)
    y = np.clip(coords[..., 1], 0, h - 1)
    x0 = np.floor(x).astype(int)
    y0 = np.floor(y).astype(int)
    x1 = np.minimum(x0 + 1, w - 1)
    y1 = np.minimum(y0 + 1, h - 1)
    wx = (x - x0)[..., None]
    wy = (y - y0)[..., None]
    bi = np.arange(b)[:, None, None]
    return ((1 - wy) * ((1 - wx) * image[bi, y0, x0] + wx * image[bi, y0, x1])
            + wy * ((1 - wx) * image[bi, y1, x0] + wx * image[bi, y1, x1]))


def test_bilinear_sample_matches_cv2_remap_inside_and_outside():
    rng = np.random.default_rng(RNG_SEED)
    b, h, w = 3, 20, 30
    image = rng.random((b, h, w, 3)).astype(np.float32)
    # Inside the image, then a margin around it to exercise the replicate border.
    for lo, hi in (((0, 0), (w - 1, h - 1)), ((-4, -3), (w + 3, h + 2))):
        coords = np.stack([rng.uniform(lo[0], hi[0], (b, h, w)),
                           rng.uniform(lo[1], hi[1], (b, h, w))], -1).astype(np.float32)
        sampled, valid = g.bilinear_sample(image, coords)
        sampled = sampled.numpy()
        np.testing.assert_allclose(sampled, _numpy_bilinear(image.astype(np.float64), coords),
                                   atol=2e-6)
        for i in range(b):
            ref = cv2.remap(image[i], coords[i, ..., 0], coords[i, ..., 1], cv2.INTER_LINEAR,
                            borderMode=cv2.BORDER_REPLICATE)
            # OpenCV quantises the sub-pixel position to 1/32 px; the error bound follows.
            assert np.abs(sampled[i] - ref).max() < 1.0 / 32
            assert np.abs(sampled[i] - ref).mean() < 5e-3
        inside = ((coords[..., 0] >= 0) & (coords[..., 0] <= w - 1)
                  & (coords[..., 1] >= 0) & (coords[..., 1] <= h - 1))
        np.testing.assert_array_equal(valid.numpy(), inside.astype(np.float32))
    # Integer coordinates reproduce the image exactly; a different output size is allowed.
    grid = np.broadcast_to(g.pixel_grid(h, w).numpy()[:5, :7], (b, 5, 7, 2))
    out, _ = g.bilinear_sample(image, grid)
    np.testing.assert_array_equal(out.numpy(), image[:, :5, :7])


def test_bilinear_sample_gradients():
    rng = np.random.default_rng(RNG_SEED)
    image = tf.constant(rng.random((2, 4, 5, 2)))
    # Fractional parts kept away from 0 and 1 (the sampler has kinks at integer coordinates).
    base = rng.integers(0, 3, (2, 3, 3, 2)).astype(np.float64)
    coords = tf.constant(base + rng.uniform(0.2, 0.8, base.shape))
    theory, numeric = tf.test.compute_gradient(lambda c: g.bilinear_sample(image, c)[0], [coords])
    np.testing.assert_allclose(theory[0], numeric[0], atol=1e-6)
    theory, numeric = tf.test.compute_gradient(lambda im: g.bilinear_sample(im, coords)[0], [image])
    np.testing.assert_allclose(theory[0], numeric[0], atol=1e-6)


def test_bilinear_sample_dynamic_shapes_and_bfloat16():
    fn = tf.function(lambda im, c: g.bilinear_sample(im, c)[0],
                     input_signature=[tf.TensorSpec([None, None, None, 3]),
                                      tf.TensorSpec([None, None, None, 2])])
    rng = np.random.default_rng(RNG_SEED)
    for b, h, w in ((1, 5, 7), (4, 8, 3)):
        image = rng.random((b, h, w, 3)).astype(np.float32)
        coords = (rng.random((b, h, w, 2)) * [w - 1, h - 1]).astype(np.float32)
        np.testing.assert_allclose(fn(image, coords).numpy(), _numpy_bilinear(image, coords),
                                   atol=2e-6)
    out, valid = g.bilinear_sample(tf.cast(image, tf.bfloat16), tf.cast(coords, tf.bfloat16))
    assert out.dtype == tf.bfloat16 and valid.shape == (4, 8, 3)
    assert g.rotation_matrix(tf.constant([[0.1, 0.0, 0.0]], tf.bfloat16)).dtype == tf.bfloat16


def test_sample_horizontal_matches_np_interp():
    rng = np.random.default_rng(RNG_SEED)
    b, h, w = 2, 4, 25
    image = rng.random((b, h, w, 2)).astype(np.float32)
    shift = rng.uniform(-8, 8, (b, h, w)).astype(np.float32)
    out = g.sample_horizontal(image, shift).numpy()
    xs = np.arange(w)
    for i in range(b):
        for y in range(h):
            for c in range(2):
                # np.interp holds the end values outside the range: the replicate border.
                ref = np.interp(xs + shift[i, y].astype(np.float64), xs, image[i, y, :, c])
                np.testing.assert_allclose(out[i, y, :, c], ref, atol=2e-6)


def test_sample_horizontal_gradient():
    rng = np.random.default_rng(RNG_SEED)
    image = tf.constant(rng.random((1, 3, 9, 2)))
    shift = tf.constant(rng.integers(-3, 3, (1, 3, 9)) + rng.uniform(0.2, 0.8, (1, 3, 9)))
    theory, numeric = tf.test.compute_gradient(lambda s: g.sample_horizontal(image, s), [shift])
    np.testing.assert_allclose(theory[0], numeric[0], atol=1e-6)
    theory, numeric = tf.test.compute_gradient(lambda im: g.sample_horizontal(im, shift), [image])
    np.testing.assert_allclose(theory[0], numeric[0], atol=1e-6)


def test_stereo_warps_follow_the_disparity_convention():
    rng = np.random.default_rng(RNG_SEED)
    w, d_px = 40, 3.0
    right = rng.random((1, 2, w, 3)).astype(np.float32)
    left = np.concatenate([np.repeat(right[:, :, :1], 3, axis=2), right[:, :, :-3]], axis=2)
    disp = np.full((1, 2, w), d_px / w, np.float32)     # left(x) = right(x - d)
    np.testing.assert_allclose(g.warp_right_to_left(right, disp).numpy(), left, atol=1e-6)
    # right(x) = left(x + d), except for the last d columns that the left view never saw.
    right_est = g.warp_left_to_right(left, disp[..., None]).numpy()
    np.testing.assert_allclose(right_est[:, :, :-3], right[:, :, :-3], atol=1e-6)


def test_disparity_depth_round_trip_and_clamps():
    fx = np.array([300.0, 150.0], np.float32)
    baseline = np.array([0.54, 0.3], np.float32)
    disp = np.array([[[0.01, 0.1, 0.3]], [[0.02, 0.2, 0.05]]], np.float32)
    depth = g.disparity_to_depth(disp, fx, baseline, 512, 0.1, 200.0).numpy()
    expected = baseline[:, None, None] * fx[:, None, None] / (disp * 512)
    np.testing.assert_allclose(depth, expected, rtol=1e-6)
    np.testing.assert_allclose(g.depth_to_disparity(depth, fx, baseline, 512).numpy(), disp,
                               rtol=1e-6)
    extreme = np.array([[[0.0, -1.0, 1e-9]], [[1.0, 1e3, np.float32(1e-30)]]], np.float32)
    with tf.GradientTape() as tape:
        x = tf.constant(extreme)
        tape.watch(x)
        z = g.disparity_to_depth(x, fx, baseline, 512, 0.1, 200.0)
    grad = tape.gradient(z, x).numpy()
    assert np.all(np.isfinite(z.numpy())) and np.all(np.isfinite(grad))
    assert z.numpy().min() >= 0.1 and z.numpy().max() <= 200.0
    assert z.numpy()[0, 0, 0] == 200.0 and z.numpy()[1, 0, 1] == 0.1
    # A scalar baseline/focal broadcasts too.
    assert g.disparity_to_depth(disp, 300.0, 0.54, 512).shape == disp.shape


# -- the exactness test ------------------------------------------------------------------------

def rendered_pair(h=72, w=144, yaw=0.05, centre_s=(0.12, -0.04, -0.5), texture_scale=2.0,
                  focal=0.62):
    """A temporal pair: target at the origin, source behind it (the previous frame) and yawed
    by ``yaw`` rad. Returns ``(intr [4] float32, target, target depth, source, T_t_to_src)``,
    fx = fy = ``focal * w``."""
    intr = np.array([focal * w, focal * w, 0.48 * w + 0.3, 0.43 * h])
    target, depth = render_scene(intr, h, w, texture_scale=texture_scale)
    R_ws = rotation_y(yaw)
    centre_s = np.asarray(centre_s, np.float64)
    source, _ = render_scene(intr, h, w, R_wc=R_ws, centre=centre_s, texture_scale=texture_scale)
    return intr.astype(np.float32), target, depth, source, relative_pose(R_ws, centre_s)


def _warp_error(intr, target, depth, source, T_t_to_src):
    """(mean, median) L1 error over valid pixels and the valid fraction."""
    coords, valid = g.inverse_warp_coords(depth[None], T_t_to_src[None].astype(np.float32),
                                          intr[None], 0.1, 200.0)
    warped, _ = g.bilinear_sample(source[None], coords)
    err = np.abs(warped.numpy()[0] - target).mean(-1)
    valid = valid.numpy()[0] > 0
    return err[valid].mean(), np.median(err[valid]), valid.mean()


def test_inverse_warp_is_exact_on_arendered_pair():
    intr, target, depth, source, T = rendered_pair()
    err_gt, median_gt, valid_fraction = _warp_error(intr, target, depth, source, T)
    err_identity = _warp_error(intr, target, depth, source, np.eye(4))[0]
    assert valid_fraction > 0.8
    # What is left is bilinear interpolation error: ~6e-4 on the smooth texture, more along the
    # crease between ground and wall where the texture is discontinuous.
    assert median_gt < 1.5e-3 and err_gt < 3e-3, (median_gt, err_gt)
    assert err_identity > 20 * err_gt
    # Small perturbations of each ingredient are clearly visible.
    T_rot = T.copy()
    T_rot[:3, :3] = rotation_y(0.01) @ T[:3, :3]     # 0.01 rad ≈ 0.9 px at this focal length
    T_trans = T.copy()
    T_trans[2, 3] *= 1.3
    wrong_k = intr * np.array([1.1, 1.0, 1.0, 1.0], np.float32)
    for err in (_warp_error(intr, target, depth, source, T_rot)[0],
                _warp_error(intr, target, depth, source, T_trans)[0],
                _warp_error(wrong_k, target, depth, source, T)[0]):
        assert err > 4 * err_gt, (err, err_gt)


def test_samplers_turn_nan_coordinates_into_nan_samples_not_errors():
    # A NaN batch must reach the trainer's non-finite guard; an out-of-range gather index
    # (NaN cast to int32) would abort the step instead.
    image = tf.random.uniform([1, 4, 6, 2])
    coords = tf.constant(np.full([1, 4, 6, 2], np.nan, np.float32))
    out, _ = g.bilinear_sample(image, coords)
    assert np.isnan(out.numpy()).all()
    shift = tf.constant(np.full([1, 4, 6], np.nan, np.float32))
    assert np.isnan(g.sample_horizontal(image, shift).numpy()).all()

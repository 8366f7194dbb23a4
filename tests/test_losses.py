"""The loss terms of eq. 3-8 against references, rendered scenes and the paper's observability
argument (a wrong focal length can be hidden by the pose only when there is no rotation)."""
from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
import tensorflow as tf

from st_monodepth import geometry as g
from st_monodepth import losses
from st_monodepth.config import LossConfig

try:
    from test_geometry import render_scene, rendered_pair
except ImportError:                                   # tests/ imported as a package
    from tests.test_geometry import render_scene, rendered_pair

BASELINE = 0.54


# -- SSIM and photometric ----------------------------------------------------------------------

def _numpy_ssim(x, y, c1=0.01 ** 2, c2=0.03 ** 2):
    def box(a):
        p = np.pad(a, [(0, 0), (1, 1), (1, 1), (0, 0)], mode="reflect")
        h, w = a.shape[1:3]
        return sum(p[:, i:i + h, j:j + w] for i in range(3) for j in range(3)) / 9.0
    mx, my = box(x), box(y)
    sx = box(x * x) - mx ** 2
    sy = box(y * y) - my ** 2
    sxy = box(x * y) - mx * my
    return (2 * mx * my + c1) * (2 * sxy + c2) / ((mx ** 2 + my ** 2 + c1) * (sx + sy + c2))


def test_ssim_identity_and_numpy_reference():
    rng = np.random.default_rng(0)
    x = rng.random((2, 9, 11, 3))
    y = np.clip(x + 0.1 * rng.normal(size=x.shape), 0, 1)
    np.testing.assert_allclose(losses.ssim(x, x).numpy(), 1.0, atol=1e-12)
    np.testing.assert_allclose(losses.ssim(x, y).numpy(), _numpy_ssim(x, y), atol=1e-10)
    s32 = losses.ssim(x.astype(np.float32), y.astype(np.float32)).numpy()
    np.testing.assert_allclose(s32, _numpy_ssim(x, y), atol=2e-5)
    assert s32.shape == x.shape                           # reflect padding keeps the size


def test_ssim_gradient_matches_finite_differences():
    rng = np.random.default_rng(1)
    x = tf.constant(rng.random((1, 5, 6, 2)))
    y = tf.constant(rng.random((1, 5, 6, 2)))
    theory, numeric = tf.test.compute_gradient(lambda v: losses.ssim(x, v), [y], delta=1e-6)
    np.testing.assert_allclose(theory[0], numeric[0], atol=1e-6)


@pytest.mark.parametrize("dtype", [tf.float32, tf.float64])
def test_box_means_as_slices_and_as_a_depthwise_convolution_agree(dtype):
    """SSIM's 3x3 means have two forms (slices; oneDNN's depthwise convolution): the same
    values and the same gradient, on the merged [N, H+2, (W+2)*C] view."""
    rng = np.random.default_rng(3)
    c = 3
    padded = tf.constant(rng.random((2, 7, 9 * c)), dtype)
    weights = tf.constant(rng.normal(size=(2, 5, 7 * c)), dtype)

    def value_and_grad(box):
        with tf.GradientTape() as tape:
            tape.watch(padded)
            means = box(padded, c)
            total = tf.reduce_sum(means * weights)
        return means.numpy(), tape.gradient(total, padded).numpy()

    slices = value_and_grad(losses._box3_valid_slices)
    depthwise = value_and_grad(losses._box3_valid_depthwise)
    tol = 1e-6 if dtype == tf.float32 else 1e-12
    for a, b in zip(depthwise, slices):
        assert a.shape == b.shape
        np.testing.assert_allclose(a, b, atol=tol)


@pytest.mark.parametrize("onednn,jit,expected", [(True, False, "DepthwiseConv2dNative"),
                                                 (False, False, "StridedSlice"),
                                                 (True, True, "StridedSlice")])
def test_box_means_pick_the_depthwise_convolution_only_on_onednns_kernels(
        monkeypatch, onednn, jit, expected):
    from st_monodepth import runtime
    monkeypatch.setattr(runtime, "onednn_enabled", lambda: onednn)
    fn = tf.function(lambda p: losses._box3_valid(p, 1), jit_compile=jit)
    ops = {op.type for op in fn.get_concrete_function(
        tf.TensorSpec([1, 4, 4], tf.float32)).graph.get_operations()}
    assert expected in ops
    assert ("DepthwiseConv2dNative" in ops) == (expected == "DepthwiseConv2dNative")


@pytest.mark.parametrize("jit", [False, True])
@pytest.mark.parametrize("size", [(2, 2, 3), (3, 2, 1), (2, 5, 2)])
def test_ssim_smallest_sizes_and_xla_match_numpy(size, jit):
    """The reflect padding and its hand-written adjoint index rows and pixel columns of the
    merged ``[N, H, W*C]`` view: check the sizes where the mirrored rows/columns coincide."""
    rng = np.random.default_rng(2)
    x = tf.constant(rng.random((2,) + size))
    y = tf.constant(rng.random((2,) + size))
    weights = tf.constant(rng.normal(size=(2,) + size))

    @tf.function(jit_compile=jit)
    def value_and_grad(v):
        with tf.GradientTape() as tape:
            tape.watch(v)
            s = losses.ssim(x, v)
            total = tf.reduce_sum(s * weights)
        return s, tape.gradient(total, v)

    s, grad = value_and_grad(y)
    np.testing.assert_allclose(s.numpy(), _numpy_ssim(x.numpy(), y.numpy()), atol=1e-10)
    numeric = tf.test.compute_gradient(
        lambda v: tf.reduce_sum(losses.ssim(x, v) * weights), [y], delta=1e-6)[1][0]
    np.testing.assert_allclose(grad.numpy().ravel(), numeric.ravel(), atol=1e-6)


def test_photometric_error_values():
    rng = np.random.default_rng(2)
    x = rng.random((2, 6, 7, 3)).astype(np.float32)
    np.testing.assert_allclose(losses.photometric_error(x, x).numpy(), 0.0, atol=1e-6)
    # Constant images: SSIM = (2 mu_x mu_y + C1) / (mu_x² + mu_y² + C1), L1 = 0.1.
    a, b = np.full((1, 4, 4, 3), 0.5), np.full((1, 4, 4, 3), 0.6)
    ssim = (2 * 0.5 * 0.6 + 1e-4) / (0.25 + 0.36 + 1e-4)
    expected = 0.85 * (1 - ssim) / 2 + 0.15 * 0.1
    out = losses.photometric_error(a, b, alpha=0.85).numpy()
    assert out.shape == (1, 4, 4)
    np.testing.assert_allclose(out, expected, rtol=1e-10)
    np.testing.assert_allclose(losses.photometric_error(a, b, alpha=0.0).numpy(), 0.1, rtol=1e-10)


def test_a_warp_that_leaves_the_image_costs_nothing_masked_and_the_unwarped_error_else():
    """All pixels thrown out of the source image (x0 far outside, as a diverged K): the
    masked mean is 0, below any correct warp's; loss.temporal_invalid=unwarped gives the
    unwarped error instead. Neither has a gradient to the pose or K there."""
    batch, _ = _fake(b=1, f=2, h=16, w=32, scales=1)
    target, source = batch["left"][:, 0], batch["left"][:, 1]
    disp, baseline = tf.fill([1, 16, 32], 0.05), tf.constant([BASELINE])
    rotation, forward = tf.zeros([1, 3]), tf.constant([[0.0, 0.0, 1.0]])
    far = tf.Variable([[18.0, 30.0, -8500.0, 8.0]])

    def term(src, translation, intrinsics, **kw):
        return losses.temporal_term(target, src, disp, rotation, translation, intrinsics,
                                    baseline, **kw)
    assert float(term(source, forward, far)) == 0.0
    with tf.GradientTape() as tape:
        unwarped_term = term(source, forward, far, invalid="unwarped")
    _, valid = losses.temporal_error_map(target, source, disp, rotation, forward, far, baseline)
    assert float(tf.reduce_max(valid)) == 0.0
    unwarped = float(tf.reduce_mean(losses.photometric_error(target, source)))
    assert unwarped > 0.1
    np.testing.assert_allclose(float(unwarped_term), unwarped, rtol=1e-6)
    grad = tape.gradient(unwarped_term, far)
    assert grad is None or float(tf.reduce_max(tf.abs(grad))) == 0.0
    # The identity warp of an identical pair is valid everywhere and costs nothing.
    same = term(target, tf.zeros([1, 3]), tf.constant([[18.0, 30.0, 16.0, 8.0]]),
                invalid="unwarped")
    assert float(same) < 1e-6
    with pytest.raises(ValueError, match=r"one of \('masked', 'unwarped'\), got 'border'"):
        term(source, forward, far, invalid="border")


def test_masked_mean():
    values = tf.constant([[1.0, 2.0], [3.0, 4.0]])
    assert float(losses.masked_mean(values, [[1, 0], [0, 1]])) == 2.5
    assert float(losses.masked_mean(values, tf.zeros([2, 2]))) == 0.0


def test_image_pyramid_is_area_downsampling():
    x = np.arange(2 * 8 * 8 * 1, dtype=np.float32).reshape(2, 8, 8, 1)
    levels = losses.image_pyramid(x, 3)
    assert [lv.shape for lv in levels] == [(2, 8, 8, 1), (2, 4, 4, 1), (2, 2, 2, 1)]
    np.testing.assert_allclose(levels[2].numpy(), x.reshape(2, 2, 4, 2, 4, 1).mean(axis=(2, 4)))


# -- stereo terms ------------------------------------------------------------------------------

def _stereo_pair(h=48, w=96):
    """Rendered rectified pair with the true per-pixel disparities of both views."""
    intr = np.array([0.6 * w, 0.6 * w, 0.5 * w - 0.2, 0.45 * h])
    left, depth_l = render_scene(intr, h, w, texture_scale=2.0)
    right, depth_r = render_scene(intr, h, w, centre=np.array([BASELINE, 0.0, 0.0]),
                                  texture_scale=2.0)
    disp = np.stack([BASELINE * intr[0] / (depth_l * w), BASELINE * intr[0] / (depth_r * w)], -1)
    return left[None], right[None], disp[None].astype(np.float32)


def test_stereo_terms_small_with_true_disparity_and_larger_with_wrong():
    left, right, disp = _stereo_pair()
    w = left.shape[2]
    true = losses.stereo_terms(left, right, disp)
    assert set(true) == {"photometric", "lr_consistency", "smoothness"}
    # Away from the strip the right camera never saw (x < d), the reconstruction is exact up
    # to interpolation; the strip is what keeps the full mean above zero.
    strip = int(np.ceil(disp[..., 0].max() * w)) + 1
    left_est = g.warp_right_to_left(right, disp[..., 0])
    interior = losses.photometric_error(left, left_est).numpy()[:, :, strip:]
    assert interior.mean() < 1e-3, interior.mean()
    for wrong_disp, factor in ((disp * 0.8, 2.5), (disp + 1.5 / w, 5.0), (disp * 0.0, 20.0)):
        wrong = losses.stereo_terms(left, right, wrong_disp)
        assert float(wrong["photometric"]) > factor * float(true["photometric"]), (wrong, true)
    # The true left and right disparities of a rendered scene are consistent with each other.
    assert float(true["lr_consistency"]) < 0.02 * float(np.mean(disp))
    swapped = losses.stereo_terms(right, left, disp)     # views swapped: nothing matches
    assert float(swapped["photometric"]) > 5 * float(true["photometric"])


def test_lr_consistency_zero_for_consistent_disparities():
    const = np.full((2, 5, 30, 2), 0.07, np.float32)
    assert float(losses.lr_consistency(const)) == pytest.approx(0.0, abs=1e-7)
    inconsistent = const.copy()
    inconsistent[..., 1] = 0.02
    assert float(losses.lr_consistency(inconsistent)) == pytest.approx(2 * 0.05, rel=1e-5)
    # The rendered pair's true disparities vary per pixel and are consistent too (see above);
    # the standalone function agrees with the one inside stereo_terms.
    left, right, disp = _stereo_pair()
    np.testing.assert_allclose(float(losses.lr_consistency(disp)),
                               float(losses.stereo_terms(left, right, disp)["lr_consistency"]),
                               rtol=1e-6)


def test_smoothness_zero_for_constant_and_edge_aware():
    rng = np.random.default_rng(4)
    image = rng.random((1, 8, 10, 3)).astype(np.float32)
    assert float(losses.edge_aware_smoothness(np.full((1, 8, 10, 2), 0.1, np.float32),
                                              image)) == 0.0
    # A disparity step at column 5, with and without an image edge at the same place.
    disp = np.zeros((1, 8, 10, 1), np.float32)
    disp[:, :, 5:] = 0.1
    flat = np.full((1, 8, 10, 3), 0.3, np.float32)
    edge = flat.copy()
    edge[:, :, 5:] = 0.8
    plain = float(losses.edge_aware_smoothness(disp, flat))
    weighted = float(losses.edge_aware_smoothness(disp, edge))
    np.testing.assert_allclose(plain, 0.1 / 9, rtol=1e-5)          # one of 9 column gaps
    np.testing.assert_allclose(weighted, plain * math.exp(-0.5), rtol=1e-5)
    # In stereo_terms each view is weighted by its own image.
    terms = losses.stereo_terms(edge, flat, np.concatenate([disp, disp], -1))
    np.testing.assert_allclose(float(terms["smoothness"]), plain + weighted, rtol=1e-5)


def test_smoothness_matches_numpy_on_random_maps():
    # Both directions, two disparity channels, weights from a 3-channel image (eq. 7).
    rng = np.random.default_rng(5)
    disp = rng.random((2, 6, 9, 2)).astype(np.float32)
    image = rng.random((2, 6, 9, 3)).astype(np.float32)
    wx = np.exp(-np.abs(np.diff(image, axis=2)).mean(-1, keepdims=True))
    wy = np.exp(-np.abs(np.diff(image, axis=1)).mean(-1, keepdims=True))
    expected = (np.mean(np.abs(np.diff(disp, axis=2)) * wx)
                + np.mean(np.abs(np.diff(disp, axis=1)) * wy))
    np.testing.assert_allclose(float(losses.edge_aware_smoothness(disp, image)), expected,
                               rtol=1e-5)


# -- total loss --------------------------------------------------------------------------------

def _fake(b=2, f=3, h=32, w=64, scales=4, seed=0, disp_value=None, rot_scale=0.01,
          trans_scale=1.0, intr=None, dtype=np.float32):
    rng = np.random.default_rng(seed)
    batch = {"left": rng.random((b, f, h, w, 3)).astype(np.float32),
             "right": rng.random((b, f, h, w, 3)).astype(np.float32),
             "intrinsics_gt": np.tile([[0.58 * w, 1.9 * h, 0.5 * w, 0.5 * h]],
                                      (b, 1)).astype(np.float32),
             "baseline_m": np.full((b,), BASELINE, np.float32)}
    disp = []
    for s in range(scales):
        shape = (b, f, h >> s, w >> s, 2)
        d = rng.uniform(0.0, 0.3, shape) if disp_value is None else np.full(shape, disp_value)
        disp.append(tf.Variable(d.astype(dtype)))
    if intr is None:
        intr = np.tile([[0.58 * w, 1.9 * h, 0.5 * w, 0.5 * h]], (b, f - 1, 1))
    rotation = rng.normal(size=(b, f - 1, 3)) * rot_scale
    translation = rng.normal(size=(b, f - 1, 3)) * trans_scale
    outputs = {"disp": disp,
               "rotation": tf.Variable(rotation.astype(dtype)),
               "translation": tf.Variable(translation.astype(dtype)),
               "intrinsics": tf.Variable(np.asarray(intr).reshape(b, f - 1, 4).astype(dtype))}
    return batch, outputs


def _loss_and_grads(batch, outputs, cfg=LossConfig(), temporal_weight=1.0):
    variables = outputs["disp"] + [outputs[k] for k in ("rotation", "translation", "intrinsics")]
    with tf.GradientTape() as tape:
        loss, terms = losses.total_loss(batch, outputs, cfg, temporal_weight)
    return loss, terms, tape.gradient(loss, variables)


def test_total_loss_keys_finite_and_gradients():
    batch, outputs = _fake()
    loss, terms, grads = _loss_and_grads(batch, outputs)
    assert set(terms) == set(losses.TERM_KEYS)
    assert all(t.shape == () and np.isfinite(t.numpy()) for t in terms.values())
    np.testing.assert_allclose(float(loss), sum(float(terms[k]) for k in losses.TERM_KEYS[:-1]),
                               rtol=1e-6)
    assert all(g_ is not None and np.all(np.isfinite(g_.numpy())) for g_ in grads)
    # Every output receives gradient (the pose and intrinsics through the temporal term).
    assert all(float(tf.reduce_max(tf.abs(g_))) > 0 for g_ in grads)
    _, terms0, grads0 = _loss_and_grads(batch, outputs, temporal_weight=0.0)
    assert float(terms0["temporal"]) == 0.0
    assert float(tf.reduce_max(tf.abs(grads0[-1]))) == 0.0       # intrinsics: temporal only
    heavy = dataclasses.replace(LossConfig(), lambda_lr=2.0, lambda_r=0.3)
    _, terms2, _ = _loss_and_grads(batch, outputs, heavy)
    np.testing.assert_allclose(float(terms2["lr_consistency"]), 2 * float(terms["lr_consistency"]),
                               rtol=1e-5)
    np.testing.assert_allclose(float(terms2["smoothness"]), 3 * float(terms["smoothness"]),
                               rtol=1e-5)


@pytest.mark.parametrize("case", ["disp_tiny", "disp_one", "huge_pose", "bad_intrinsics"])
def test_total_loss_survives_extreme_outputs(case):
    h, w = 32, 64
    kwargs = {"disp_tiny": dict(disp_value=1e-6), "disp_one": dict(disp_value=1.0),
              "huge_pose": dict(rot_scale=1e3, trans_scale=1e3),
              "bad_intrinsics": dict(intr=np.tile([[0.0, -5.0, 1e6, -1e6]], (2, 2, 1)))}[case]
    batch, outputs = _fake(h=h, w=w, **kwargs)
    loss, terms, grads = _loss_and_grads(batch, outputs)
    assert all(np.isfinite(t.numpy()) for t in terms.values()), terms
    assert all(np.all(np.isfinite(g_.numpy())) for g_ in grads)


def test_total_loss_without_source_frames_is_stereo_only():
    batch, outputs = _fake(f=1)
    outputs.update(rotation=tf.zeros([2, 0, 3]), translation=tf.zeros([2, 0, 3]),
                   intrinsics=tf.zeros([2, 0, 4]))
    loss, terms = losses.total_loss(batch, outputs, LossConfig())
    assert float(terms["temporal"]) == 0.0 and np.isfinite(float(loss))


def test_total_loss_mixed_precision_outputs_and_dynamic_shapes():
    batch, outputs = _fake(b=2, f=2, h=16, w=32, scales=2, dtype=np.float32)
    cfg = dataclasses.replace(LossConfig(), num_scales=2)
    bf16 = {k: ([tf.cast(d, tf.bfloat16) for d in v] if k == "disp" else tf.cast(v, tf.bfloat16))
            for k, v in outputs.items()}
    loss_bf16, _ = losses.total_loss(batch, bf16, cfg)
    loss_f32, _ = losses.total_loss(batch, outputs, cfg)
    assert loss_bf16.dtype == tf.float32
    np.testing.assert_allclose(float(loss_bf16), float(loss_f32), rtol=2e-2)

    spec = {"left": tf.TensorSpec([None, None, 16, 32, 3]),
            "right": tf.TensorSpec([None, None, 16, 32, 3]),
            "baseline_m": tf.TensorSpec([None])}
    out_spec = {"disp": [tf.TensorSpec([None, None, 16, 32, 2]),
                         tf.TensorSpec([None, None, 8, 16, 2])],
                "rotation": tf.TensorSpec([None, None, 3]),
                "translation": tf.TensorSpec([None, None, 3]),
                "intrinsics": tf.TensorSpec([None, None, 4])}
    fn = tf.function(lambda bt, out: losses.total_loss(bt, out, cfg)[0],
                     input_signature=[spec, out_spec])
    for b, f in ((2, 2), (3, 3)):
        bt, out = _fake(b=b, f=f, h=16, w=32, scales=2, seed=b)
        bt = {k: bt[k] for k in spec}
        out = {k: ([tf.convert_to_tensor(d) for d in v] if k == "disp" else tf.convert_to_tensor(v))
               for k, v in out.items()}
        np.testing.assert_allclose(float(fn(bt, out)), float(losses.total_loss(bt, out, cfg)[0]),
                                   rtol=1e-5)


@pytest.mark.parametrize("invalid", ["masked", "unwarped"])
def test_total_loss_normalisation_matches_the_single_scale_terms(invalid):
    """One scale by hand: stereo terms averaged over all B·F frames, the temporal term a
    mean over all B·S (t, t') pairs (of the valid pixels, or of every pixel with the invalid
    ones at their unwarped error), weights applied."""
    b, f, h, w = 2, 3, 16, 32
    batch, outputs = _fake(b=b, f=f, h=h, w=w, scales=1)
    cfg = dataclasses.replace(LossConfig(), num_scales=1, lambda_p=0.7, lambda_te=1.3,
                              temporal_invalid=invalid)
    _, terms = losses.total_loss(batch, outputs, cfg, temporal_weight=0.5)
    left = batch["left"].reshape(-1, h, w, 3)
    right = batch["right"].reshape(-1, h, w, 3)
    disp = outputs["disp"][0].numpy()
    stereo = losses.stereo_terms(left, right, disp.reshape(-1, h, w, 2))
    np.testing.assert_allclose(float(terms["photometric_stereo"]),
                               0.7 * float(stereo["photometric"]), rtol=1e-5)
    np.testing.assert_allclose(float(terms["lr_consistency"]), float(stereo["lr_consistency"]),
                               rtol=1e-5)
    np.testing.assert_allclose(float(terms["smoothness"]), 0.1 * float(stereo["smoothness"]),
                               rtol=1e-5)
    pixels, masks, invalid_share = [], [], []
    for i in range(b):
        for j in range(1, f):
            target, source = batch["left"][i:i + 1, 0], batch["left"][i:i + 1, j]
            e, m = losses.temporal_error_map(
                target, source, disp[i:i + 1, 0, ..., 0],
                outputs["rotation"][i:i + 1, j - 1], outputs["translation"][i:i + 1, j - 1],
                outputs["intrinsics"][i:i + 1, j - 1], batch["baseline_m"][i:i + 1])
            unwarped = losses.photometric_error(target, source).numpy()
            pixels.append(np.where(m.numpy() > 0, e.numpy(), unwarped))
            masks.append(m.numpy())
            invalid_share.append((m.numpy() == 0).mean())
    assert 0 < np.mean(invalid_share) < 1          # both kinds of pixel are in the batch
    masks = np.stack(masks)
    pooled = (np.sum(np.stack(pixels) * masks) / np.sum(masks) if invalid == "masked"
              else np.mean(np.stack(pixels)))
    np.testing.assert_allclose(float(terms["temporal"]), 1.3 * 0.5 * pooled, rtol=1e-5)


# -- observability of the focal length (the paper's proof, section "Learning the intrinsics") -

def _temporal_pyramid_loss(pyramids, intr, rotation, translation, num_scales):
    target, source, disp = pyramids
    total = 0.0
    for s in range(num_scales):
        k = g.scale_intrinsics(intr[None], 2.0 ** -s, 2.0 ** -s)
        total += losses.temporal_term(target[s], source[s], disp[s], rotation[None],
                                      translation[None], k, tf.constant([BASELINE]))
    return total


def _fit_pose(yaw, focal_error, steps=300, h=96, w=192, num_scales=2):
    """Minimise the temporal loss over the 6-DoF pose alone, from zero, with fx fixed to
    ``(1 + focal_error)`` times the truth. Depth comes from the true disparity through the
    loss's own ``z = B f̂x / (d W)``, as in training. Returns (final loss, loss at the truth,
    fitted translation, true translation)."""
    intr, target, depth, source, T_t_to_src = rendered_pair(h, w, yaw=yaw,
                                                            centre_s=(0.12, -0.04, -0.6),
                                                            focal=0.5)
    T_src_to_t = np.linalg.inv(T_t_to_src)
    rot_true = g.matrix_to_axis_angle(T_src_to_t[:3, :3]).numpy().astype(np.float32)
    trans_true = T_src_to_t[:3, 3].astype(np.float32)
    disp = (BASELINE * intr[0] / (depth * w)).astype(np.float32)
    pyramids = (losses.image_pyramid(target[None], num_scales),
                losses.image_pyramid(source[None], num_scales),
                [lv[..., 0] for lv in losses.image_pyramid(disp[None, ..., None], num_scales)])
    at_truth = float(_temporal_pyramid_loss(pyramids, intr, rot_true, trans_true, num_scales))
    wrong = tf.constant(intr * np.array([1 + focal_error, 1, 1, 1], np.float32))
    rotation = tf.Variable(tf.zeros(3))
    translation = tf.Variable(tf.zeros(3))
    schedule = tf.keras.optimizers.schedules.PiecewiseConstantDecay(
        [int(0.6 * steps), int(0.85 * steps)], [1e-2, 2e-3, 4e-4])
    opt = tf.keras.optimizers.Adam(schedule)

    @tf.function
    def step():
        with tf.GradientTape() as tape:
            loss = _temporal_pyramid_loss(pyramids, wrong, rotation, translation, num_scales)
        opt.apply_gradients(zip(tape.gradient(loss, [rotation, translation]),
                                [rotation, translation]))
        return loss

    for _ in range(steps):
        step()
    final = float(_temporal_pyramid_loss(pyramids, wrong, rotation, translation, num_scales))
    return final, at_truth, translation.numpy(), trans_true


@pytest.mark.slow   # 13-58 s here: make test stays within 8 min; make test-all runs it
def test_wrong_focal_length_is_hidden_by_translation_but_not_by_rotation():
    # Pure translation: scaling the y and z components of t by 1.2 compensates fx × 1.2 exactly
    # (K̂ t̂ = K t), so the pose optimum reaches the loss of the truth.
    final_t, truth_t, trans_fit, trans_true = _fit_pose(yaw=0.0, focal_error=0.2)
    assert final_t < 1.05 * truth_t, (final_t, truth_t)
    np.testing.assert_allclose(trans_fit, trans_true * [1.0, 1.2, 1.2], atol=0.02)
    # With 0.05 rad of yaw, K̂ R̂ K̂⁻¹ cannot equal K R K⁻¹: the loss stays clearly
    # higher...
    final_r, truth_r, _, _ = _fit_pose(yaw=0.05, focal_error=0.2)
    assert final_r > 1.15 * truth_r, (final_r, truth_r)
    # ...and not because the optimiser failed: with the right focal length it gets there.
    final_ok, truth_ok, _, _ = _fit_pose(yaw=0.05, focal_error=0.0)
    assert final_ok < 1.05 * truth_ok, (final_ok, truth_ok)
    assert (final_r - truth_r) > 5 * max(final_t - truth_t, 0.01 * truth_t)

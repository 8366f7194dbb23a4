"""The combined and separate networks: contract, validation, parameters, init, gradients."""
import dataclasses

import numpy as np
import pytest
import tensorflow as tf

from st_monodepth import runtime
from st_monodepth.config import PARAMETER_GROUPS, Config, ModelConfig, scaled_widths
from st_monodepth.model import (STMonoDepth, architecture_plan, build_model, count_parameters,
                                flops_breakdown, forward_gflops, motion_feature_width,
                                profiled_flops)
from st_monodepth.networks.motion import NormalizedDifference, code_norm

H, W = 32, 64
SMALL = ModelConfig(num_blocks=4, width_multiplier=0.25, fc_units=(32, 16))


def small(arch: str, **changes) -> ModelConfig:
    return dataclasses.replace(SMALL, arch=arch, **changes)


@pytest.fixture(scope="module")
def models():
    return {arch: build_model(small(arch), H, W, seed=0) for arch in ("combined", "separate")}


def _frames(batch, frames, seed=0, h=H, w=W):
    return tf.random.stateless_uniform([batch, frames, h, w, 3], seed=[seed, 1])


@pytest.mark.parametrize("arch", ["combined", "separate"])
@pytest.mark.parametrize("batch,frames", [(1, 2), (3, 3)])
def test_output_contract(models, arch, batch, frames):
    out = models[arch](_frames(batch, frames), training=False)
    assert set(out) == {"disp", "rotation", "translation", "intrinsics"}
    assert len(out["disp"]) == SMALL.num_scales
    for s, d in enumerate(out["disp"]):
        assert d.shape == (batch, frames, H // 2 ** s, W // 2 ** s, 2) and d.dtype == tf.float32
        assert float(tf.reduce_min(d)) > 0 and float(tf.reduce_max(d)) < SMALL.max_disparity
    for key, n in (("rotation", 3), ("translation", 3), ("intrinsics", 4)):
        assert out[key].shape == (batch, frames - 1, n) and out[key].dtype == tf.float32
    # Near-identity motion at initialisation.
    assert float(tf.reduce_max(tf.abs(out["rotation"]))) < 1e-3
    assert float(tf.reduce_max(tf.abs(out["translation"]))) < 1e-2


def test_input_size_validation():
    with pytest.raises(ValueError, match=r"height 40 is not divisible by 2\*\*num_blocks = "
                                         r"2\*\*4 = 16"):
        build_model(small("combined"), 40, 64)
    with pytest.raises(ValueError, match=r"width 100 .*2\*\*3 = 8"):
        build_model(small("separate", num_blocks=3, num_scales=3), 32, 100)
    with pytest.raises(ValueError, match="num_scales"):
        build_model(small("combined", num_blocks=3, num_scales=4), 32, 64)
    with pytest.raises(ValueError, match="arch"):
        build_model(small("shared"), 32, 64)


def test_call_rejects_bad_inputs(models):
    m = models["combined"]
    with pytest.raises(ValueError, match=r"width 72 not divisible by 2\*\*num_blocks"):
        m(tf.zeros([1, 2, 32, 72, 3]))
    with pytest.raises(ValueError, match="F >= 2"):
        m(tf.zeros([1, 1, 32, 64, 3]))
    with pytest.raises(ValueError, match=r"\[B, F, H, W, 3\]"):
        m(tf.zeros([2, 32, 64, 3]))


def _fc_input_width(cfg: ModelConfig, height: int, width: int) -> int:
    """What the first layer of each combined FC group reads, from first principles:
    2 frames (and their difference with "normalized_difference") x (h_N x w_N cells for
    "flatten", 1 for "gap") x C' channels."""
    n = cfg.num_blocks
    c = cfg.motion_code_channels or scaled_widths(cfg.encoder_widths, cfg.width_multiplier, n)[-1]
    cells = (height // 2 ** n) * (width // 2 ** n) if cfg.motion_features == "flatten" else 1
    codes = 3 if cfg.motion_pair == "normalized_difference" else 2
    return codes * cells * c


def _motion_code_params(cfg: ModelConfig) -> int:
    c_n = scaled_widths(cfg.encoder_widths, cfg.width_multiplier, cfg.num_blocks)[-1]
    c = cfg.motion_code_channels
    return c_n * c + c if c else 0


def _pose_cnn_params(cfg: ModelConfig) -> int:
    cfg = dataclasses.replace(cfg, arch="separate")
    return sum(s.params for s in architecture_plan(cfg, 128, 128) if s.part == "pose_cnn")


def _expected_difference(cfg: ModelConfig, height: int, width: int) -> int:
    """separate - combined = pose CNN - (FC input width difference) x fc_units[0] x 3
    - the combined arch's motion_code conv."""
    width_diff = _fc_input_width(cfg, height, width) - cfg.pose_cnn_widths[-1]
    return _pose_cnn_params(cfg) - width_diff * cfg.fc_units[0] * 3 - _motion_code_params(cfg)


def test_combined_is_smaller_by_exactly_the_shared_encoder(models):
    """separate - combined = pose CNN - (FC input width difference) x first FC layer x 3
    - motion_code conv.

    Everything else (depth net, FC layers after the first, all biases) is identical; the
    first layer of each FC group reads 2*h_N*w_N*C' flattened features (combined, "flatten":
    t and t' bottlenecks, C' = motion_code_channels or C_N), 2*C' ("gap") or C_pose
    (separate: the pose CNN's pooled output)."""
    comb, sep = count_parameters(models["combined"]), count_parameters(models["separate"])
    assert SMALL.motion_features == "flatten" and SMALL.motion_code_channels == 0
    assert comb["pose_cnn"] == 0 and sep["pose_cnn"] == _pose_cnn_params(SMALL)
    assert comb["motion_code"] == sep["motion_code"] == 0
    assert comb["encoder"] == sep["encoder"] and comb["decoder"] == sep["decoder"]
    assert sep["total"] - comb["total"] == _expected_difference(SMALL, H, W) > 0
    # The same identity at the presets' sizes, from the plan (checked against built models
    # in test_plan_matches_the_built_model and test_motion_features): as configured, where
    # combined must stay the smaller one, and for every motion option.
    for preset in ("paper", "cpu"):
        cfg = Config.load(preset)
        h, w = cfg.data.height, cfg.data.width
        variants = [cfg.model] + [
            dataclasses.replace(cfg.model, motion_features=mf, motion_code_channels=c)
            for mf in ("flatten", "gap") for c in (0, 32)]
        for k, model_cfg in enumerate(variants):
            totals = {arch: sum(s.params for s in architecture_plan(
                dataclasses.replace(model_cfg, arch=arch), h, w))
                for arch in ("combined", "separate")}
            diff = totals["separate"] - totals["combined"]
            assert diff == _expected_difference(model_cfg, h, w), (preset, model_cfg)
            if k == 0:
                assert diff > 0, f"{preset}: combined is not smaller than separate"


@pytest.mark.parametrize("arch", ["combined", "separate"])
def test_plan_matches_the_built_model(models, arch):
    plan = architecture_plan(small(arch), H, W)
    counts = count_parameters(models[arch])
    assert sum(s.params for s in plan) == counts["total"] == models[arch].count_params()
    for part in ("encoder", "decoder", "pose_cnn"):
        assert sum(s.params for s in plan if s.part == part) == counts[part]


@pytest.mark.parametrize("features,channels", [("flatten", 0), ("flatten", 8), ("gap", 0),
                                               ("gap", 8)])
def test_motion_features(models, features, channels):
    """Both motion options build, their FC groups read the expected width, the accounting
    matches the built model, and the combined/separate identity holds for each."""
    cfg = small("combined", motion_features=features, motion_code_channels=channels)
    m = models["combined"] if (features, channels) == ("flatten", 0) else \
        build_model(cfg, H, W, seed=0)
    # 2 frames x 2x4 bottleneck cells (flatten) x C' (8, or C_N = 256 x 0.25 = 64).
    expected = {("flatten", 0): 1024, ("flatten", 8): 128, ("gap", 0): 128, ("gap", 8): 16}
    width = expected[(features, channels)]
    assert width == _fc_input_width(cfg, H, W) == motion_feature_width(cfg, H, W)
    for head in (m.translation_head, m.rotation_head, m.intrinsics_head):
        assert head.hidden[0].kernel.shape == (width, SMALL.fc_units[0])
    counts = count_parameters(m)
    plan = architecture_plan(cfg, H, W)
    assert sum(s.params for s in plan) == counts["total"] == m.count_params()
    assert counts["motion_code"] == _motion_code_params(cfg) \
        == sum(s.params for s in plan if s.part == "motion_code")
    assert (m.motion_reduce is not None) == (channels > 0)
    assert ("motion_code" in m.parameter_groups()) == (channels > 0)
    assert set(m.parameter_groups()) <= set(PARAMETER_GROUPS)   # what the config accepts
    sep = count_parameters(models["separate"])
    assert sep["total"] - counts["total"] == _expected_difference(cfg, H, W)
    # Eager motion() agrees with call().
    x = _frames(2, 3, seed=4)
    out, mo = m(x, training=False), m.motion(x[:, 0], x[:, 2])
    for key in ("rotation", "translation", "intrinsics"):
        np.testing.assert_allclose(mo[key], out[key][:, 1], rtol=1e-4, atol=1e-6)

    # Other input sizes: depth() always works; the motion path only with "gap".
    other = _frames(1, 2, seed=5, h=48, w=96)
    assert [d.shape for d in m.depth(other[:, 0])][0] == (1, 48, 96, 2)
    if features == "gap":
        assert m.motion(other[:, 0], other[:, 1])["intrinsics"].shape == (1, 4)
        assert m(other)["rotation"].shape == (1, 1, 3)
    else:
        msg = (r"flattened \(2, 4\) bottleneck \(input 32x64\); got a \(3, 6\) one: resize "
               r"inputs to the training size")
        with pytest.raises(ValueError, match=msg):
            m.motion(other[:, 0], other[:, 1])
        with pytest.raises(ValueError, match=msg):
            m(other)
        dynamic = tf.function(m.motion, jit_compile=False)
        with pytest.raises(ValueError, match="static input sizes"):
            dynamic.get_concrete_function(*[tf.TensorSpec([None, None, None, 3])] * 2)
    if channels:
        _assert_every_variable_gets_a_gradient(m)


def test_normalized_difference_reads_both_codes_and_their_normalised_difference(models):
    """The FC groups read [LN(code_t), LN(code_t'), LN(LN(code_t) - LN(code_t'))]: 3 codes
    wide, the same in call() and motion(), and the difference has unit size even when the
    frames' codes differ by 1e-4 of their size."""
    cfg = small("combined", motion_pair="normalized_difference")
    m = build_model(cfg, H, W, seed=0)
    width = motion_feature_width(cfg, H, W)
    assert width == _fc_input_width(cfg, H, W) == 3 * 2 * 4 * 64 \
        == 3 * motion_feature_width(SMALL, H, W) // 2
    for head in (m.translation_head, m.rotation_head, m.intrinsics_head):
        assert head.hidden[0].kernel.shape == (width, SMALL.fc_units[0])
    assert m.heads_net.inputs[0].shape[-1] == width
    plan = architecture_plan(cfg, H, W)
    assert sum(s.params for s in plan) == count_parameters(m)["total"] == m.count_params()
    # Nothing new to train: the same variables, by name, as the concatenating model.
    assert [v.path for v in m.trainable_variables] \
        == [v.path for v in models["combined"].trainable_variables]
    x = _frames(2, 3, seed=6)
    out = m(x, training=False)
    for src in (1, 2):      # src 2 is later than the target: call() feeds it as (t', t)
        mo = m.motion(x[:, 0], x[:, src])
        for key in ("rotation", "translation", "intrinsics"):
            np.testing.assert_allclose(mo[key], out[key][:, src - 1], rtol=1e-4, atol=1e-6)
    _assert_every_variable_gets_a_gradient(m)

    # The layer itself, on two normalised codes that differ by 1e-4 of their size (about
    # where the epsilon, 1e-10 on the variance, starts to matter).
    a, b = _nearly_equal_codes()
    norm, pair = code_norm(), NormalizedDifference()
    ca, cb = norm(a).numpy(), norm(b).numpy()
    f = pair([ca, cb]).numpy()
    np.testing.assert_array_equal(f[:, :40], ca)
    np.testing.assert_array_equal(f[:, 40:80], cb)
    want = _normalized(ca - cb, pair.norm.epsilon)
    np.testing.assert_allclose(f[:, 80:], want, rtol=1e-3, atol=1e-3)
    np.testing.assert_allclose(f[:, 80:].std(-1), 1.0, rtol=1e-2)
    # A code of ~1e-3 (as the cpu preset's bottleneck shrank to) is normalised, not left small.
    np.testing.assert_allclose(norm(1e-3 * a).numpy().std(-1), 1.0, rtol=1e-4)
    assert norm.epsilon == pair.norm.epsilon == 1e-10
    assert not pair.trainable_weights and not norm.trainable_weights


def _nearly_equal_codes():
    """Two [3, 40] codes that differ by about 1e-4 of their size."""
    rng = np.random.default_rng(0)
    a = rng.normal(size=(3, 40)).astype(np.float32)
    return a, a + 1e-4 * rng.normal(size=a.shape).astype(np.float32)


def _normalized(d, epsilon):
    """Layer normalisation without scale or shift, the reference for NormalizedDifference."""
    return (d - d.mean(-1, keepdims=True)) / np.sqrt(d.var(-1, keepdims=True) + epsilon)


def test_normalized_difference_stays_float32_under_mixed_bfloat16(bfloat16_policy):
    """bfloat16 would round a 1e-4 difference of two codes away; the layer keeps float32."""
    a, b = _nearly_equal_codes()
    norm, pair = code_norm(), NormalizedDifference()
    assert pair.compute_dtype == "float32"
    ca, cb = norm(a), norm(b)
    f = pair([ca, cb])
    assert f.dtype == tf.float32
    want = _normalized(ca.numpy() - cb.numpy(), 1e-10)
    np.testing.assert_allclose(f.numpy()[:, 80:], want, rtol=1e-3, atol=1e-3)


def test_fc_activation_is_used_by_every_fc_group():
    for act, at_minus_one in (("relu", 0.0), ("leaky_relu", -0.2)):
        m = build_model(small("combined", fc_activation=act), H, W, seed=0)
        for head in (m.translation_head, m.rotation_head, m.intrinsics_head):
            for layer in head.hidden:
                assert float(layer.activation(tf.constant(-1.0))) == pytest.approx(at_minus_one)
    with pytest.raises(ValueError, match=r"model.fc_activation must be one of \('relu', "
                                         r"'leaky_relu'\), got 'tanh'"):
        build_model(small("combined", fc_activation="tanh"), H, W)
    with pytest.raises(ValueError, match="needs arch combined"):
        build_model(small("separate", motion_pair="normalized_difference"), H, W)


def test_flatten_heads_depend_on_the_build_size():
    """With "gap" every weight is size-independent; with "flatten" the first FC layers grow
    with the bottleneck grid (2x4 at 32x64, 4x4 at 64x64), by exactly the extra inputs."""
    for features, channels in (("gap", 0), ("flatten", 8)):
        cfg = small("combined", motion_features=features, motion_code_channels=channels,
                    width_multiplier=0.125)
        a = count_parameters(build_model(cfg, 32, 64))["total"]
        b = count_parameters(build_model(cfg, 64, 64))["total"]
        cells = 0 if features == "gap" else 4 * 4 - 2 * 4
        assert b - a == 2 * cells * channels * cfg.fc_units[0] * 3 \
            == (motion_feature_width(cfg, 64, 64) - motion_feature_width(cfg, 32, 64)) \
            * cfg.fc_units[0] * 3


def test_analytic_flops_match_tf_profiler(models):
    """forward_gflops counts convolutions and bias adds; tf.profiler on the traced depth()
    graph must agree exactly on those ops, and they must be ~all of its total."""
    counted = profiled_flops(models["separate"], H, W)
    # MatMul: SmallMapConv2D convolves the smallest maps as a matmul over patches.
    conv_like = sum(counted.get(k, 0)
                    for k in ("Conv2D", "Conv2DBackpropInput", "MatMul", "BiasAdd"))
    assert conv_like == pytest.approx(forward_gflops(small("separate"), H, W) * 1e9, rel=1e-9)
    assert conv_like / sum(counted.values()) > 0.99
    fb = flops_breakdown(small("separate"), H, W)
    assert fb["motion_per_pair"] > fb["heads"] > 0 and fb["pose_cnn"] > 0
    assert fb["motion_code"] == 0
    assert flops_breakdown(small("combined"), H, W)["pose_cnn"] == 0
    # The motion_code 1x1 conv (C_N = 64 -> 8 on the 2x4 bottleneck, t and t') is in "heads".
    base = flops_breakdown(small("combined", motion_features="gap"), H, W)
    coded = flops_breakdown(small("combined", motion_features="gap", motion_code_channels=8),
                            H, W)
    per_frame = 2 * 64 * 8 * (2 * 4) + 8 * (2 * 4)
    assert coded["motion_code"] * 1e9 == pytest.approx(2 * per_frame, rel=1e-12)
    fc_saved = 3 * 2 * (2 * 64 - 2 * 8) * SMALL.fc_units[0]   # narrower first FC layers
    assert (coded["heads"] - base["heads"]) * 1e9 == pytest.approx(2 * per_frame - fc_saved,
                                                                   rel=1e-9)
    assert coded["motion_per_pair"] == coded["heads"]


def test_parameter_groups_partition_the_variables(models):
    for arch, m in models.items():
        groups = m.parameter_groups()
        expected = {"encoder", "decoder", "translation", "rotation", "intrinsics",
                    "intrinsics_code"}
        assert set(groups) == (expected | {"pose_cnn"} if arch == "separate" else expected)
        ids = [id(v) for vs in groups.values() for v in vs]
        assert len(ids) == len(set(ids)) == len(m.trainable_variables)
        assert all(len(vs) > 0 for vs in groups.values())


def test_intrinsics_start_in_the_configured_ranges_and_depend_on_the_seed():
    cfg = small("combined", width_multiplier=0.125, fc_units=(16,))
    x = _frames(2, 3, seed=5)
    seen = []
    for seed in (0, 1, 2):
        m = build_model(cfg, H, W, seed=seed)
        intr = m(x)["intrinsics"].numpy() / np.array([W, H, W, H], np.float32)
        for j, (lo, hi) in enumerate((cfg.init_fx_range, cfg.init_fy_range, cfg.init_x0_range,
                                      cfg.init_y0_range)):
            assert np.all(intr[..., j] >= lo - 1e-3) and np.all(intr[..., j] <= hi + 1e-3)
        # The tiny output kernel keeps every sample within ~1e-3 of the drawn value.
        np.testing.assert_allclose(intr.reshape(-1, 4), np.broadcast_to(
            m.init_intrinsics, (intr.size // 4, 4)), atol=2e-3)
        seen.append(intr[0, 0])
    assert not np.allclose(seen[0], seen[1]) and not np.allclose(seen[1], seen[2])
    # The same seed gives the same network.
    again = build_model(cfg, H, W, seed=1)(x)["intrinsics"].numpy() / np.float32([W, H, W, H])
    np.testing.assert_array_equal(again[0, 0], seen[1])


@pytest.mark.parametrize("arch", ["combined", "separate"])
def test_every_trainable_variable_gets_a_gradient(models, arch):
    _assert_every_variable_gets_a_gradient(models[arch])


def _assert_every_variable_gets_a_gradient(m):
    x = _frames(2, 3, seed=7)
    rng = np.random.default_rng(0)
    with tf.GradientTape() as tape:
        out = m(x, training=True)
        # Random weights per output element so no term cancels by symmetry.
        terms = [tf.reduce_mean(d * rng.normal(size=d.shape).astype(np.float32))
                 for d in out["disp"]]
        for key, scale in (("rotation", 1e2), ("translation", 1e1), ("intrinsics", 1e-2)):
            v = out[key]
            terms.append(scale * tf.reduce_mean(v * rng.normal(size=v.shape).astype(np.float32)))
        loss = tf.add_n(terms)
    grads = tape.gradient(loss, m.trainable_variables)
    missing = [v.path for v, g in zip(m.trainable_variables, grads)
               if g is None or not np.any(g.numpy() != 0)]
    assert not missing, f"no gradient for {missing}"


@pytest.mark.parametrize("key,scaled", [("depth_gradient_to_encoder", "depth"),
                                        ("motion_gradient_to_encoder", "motion")])
def test_gradient_share_scales_only_its_paths_gradient_into_the_encoder(models, key, scaled):
    """Same seed: the same outputs; the named path's loss reaches the encoder scaled by the
    share (and its own layers unscaled), the other path's loss reaches it unscaled."""
    x = _frames(2, 2, seed=5)
    shared = build_model(small("combined", **{key: 0.25}), H, W, seed=0)

    def grads(m, part):
        with tf.GradientTape() as tape:
            out = m(x, training=True)
            loss = (tf.add_n([tf.reduce_sum(d) for d in out["disp"]]) if part == "depth"
                    else tf.reduce_sum(out["rotation"]) + tf.reduce_sum(out["translation"]))
        own = m.decoder if part == "depth" else m.rotation_head
        return out, *tape.gradient(loss, [m.encoder.trainable_variables,
                                          own.trainable_variables])

    for part in ("depth", "motion"):
        out1, enc1, own1 = grads(models["combined"], part)
        out2, enc2, own2 = grads(shared, part)
        for k in ("rotation", "translation", "intrinsics"):
            np.testing.assert_array_equal(out1[k], out2[k])
        for d1, d2 in zip(out1["disp"], out2["disp"]):
            np.testing.assert_array_equal(d1, d2)
        ratio = 0.25 if part == scaled else 1.0
        for g1, g2 in zip(enc1, enc2):
            np.testing.assert_allclose(g2, ratio * g1.numpy(), rtol=1e-4, atol=1e-8)
        for g1, g2 in zip(own1, own2):
            np.testing.assert_allclose(g2, g1, rtol=1e-5, atol=1e-8)


@pytest.mark.parametrize("arch", ["combined", "separate"])
def test_conv_gradients_reach_every_layer_and_give_the_same_gradients(arch):
    """model.conv_gradients sets every convolution layer; "forward" and "tensorflow" give the
    same outputs and the same gradient for every variable."""
    from st_monodepth.layers import Deconv2D, SmallMapConv2D
    x = _frames(2, 2, seed=6)
    results = []
    for mode in ("forward", "tensorflow"):
        m = build_model(small(arch, conv_gradients=mode), H, W, seed=0)
        convs = [layer for layer in m._flatten_layers()
                 if isinstance(layer, (SmallMapConv2D, Deconv2D))]
        assert convs and {layer.gradients for layer in convs} == {mode}
        with tf.GradientTape() as tape:
            out = m(x, training=True)
            loss = (tf.add_n([tf.reduce_sum(d * d) for d in out["disp"]])
                    + tf.reduce_sum(out["rotation"]) + tf.reduce_sum(out["translation"]))
        results.append((loss.numpy(), tape.gradient(loss, m.trainable_variables),
                        [v.path for v in m.trainable_variables]))
    (loss_f, grads_f, paths), (loss_t, grads_t, paths_t) = results
    assert paths == paths_t and loss_f == loss_t
    for g_f, g_t, path in zip(grads_f, grads_t, paths):
        if g_t is None:                       # a variable this loss does not reach
            assert g_f is None, path
            continue
        g_t = g_t.numpy()
        np.testing.assert_allclose(g_f.numpy(), g_t, rtol=1e-4, atol=1e-5 * np.abs(g_t).max(),
                                   err_msg=path)


def test_gradient_shares_are_checked():
    with pytest.raises(ValueError, match=r"model.depth_gradient_to_encoder must be >= 0"):
        build_model(small("combined", depth_gradient_to_encoder=-0.5), H, W)
    with pytest.raises(ValueError, match=r"motion_gradient_to_encoder=0.5 needs arch combined"):
        build_model(small("separate", motion_gradient_to_encoder=0.5), H, W)


@pytest.mark.parametrize("arch", ["combined", "separate"])
def test_depth_and_motion_agree_with_call(models, arch):
    m = models[arch]
    x = _frames(2, 3, seed=3)
    out = m(x, training=False)
    depth = tf.function(m.depth, jit_compile=False,
                        input_signature=[tf.TensorSpec([None, H, W, 3], tf.float32)])
    motion = tf.function(m.motion, jit_compile=False,
                         input_signature=[tf.TensorSpec([None, H, W, 3], tf.float32)] * 2)
    for f in range(3):
        for s, d in enumerate(depth(x[:, f])):
            np.testing.assert_allclose(d, out["disp"][s][:, f], rtol=1e-4, atol=1e-6)
    for src in (1, 2):
        mo = motion(x[:, 0], x[:, src])
        for key in ("rotation", "translation", "intrinsics"):
            np.testing.assert_allclose(mo[key], out[key][:, src - 1], rtol=1e-4, atol=1e-6)
    # Dynamic batch: one trace, several batch sizes.
    assert [d.shape[0] for d in depth(x[:1, 0])] == [1] * SMALL.num_scales
    assert motion(x[:1, 0], x[:1, 1])["intrinsics"].shape == (1, 4)


def test_tf_function_call_with_dynamic_batch(models):
    m = models["combined"]
    step = tf.function(lambda x: m(x, training=False), jit_compile=False,
                       input_signature=[tf.TensorSpec([None, 3, H, W, 3], tf.float32)])
    for batch in (1, 2):
        out = step(_frames(batch, 3))
        assert out["disp"][0].shape == (batch, 3, H, W, 2)
        assert out["rotation"].shape == (batch, 2, 3)


def test_config_round_trip_rebuilds_the_same_network(models):
    m = models["separate"]
    clone = STMonoDepth.from_config(m.get_config())
    x = _frames(1, 2, seed=9)
    np.testing.assert_allclose(clone(x)["disp"][0], m(x)["disp"][0], rtol=1e-6)
    assert clone.count_params() == m.count_params()


def test_checkpoint_restores_every_variable(models, tmp_path):
    """The trainer checkpoints with tf.train.Checkpoint, which does not follow layers kept
    only in Keras-tracked lists: every variable must be in the checkpoint."""
    src = models["separate"]
    dst = build_model(small("separate"), H, W, seed=123)
    path = tf.train.Checkpoint(model=src).save(str(tmp_path / "ckpt"))
    stored = [name for name, _ in tf.train.list_variables(path)
              if name.startswith("model/")]
    assert len(stored) == len(src.variables)
    tf.train.Checkpoint(model=dst).restore(path).assert_existing_objects_matched()
    for a, b in zip(src.variables, dst.variables):
        np.testing.assert_array_equal(a.numpy(), b.numpy(), err_msg=a.path)
    assert any(name.startswith("model/encoder/block1_conv_s2/") for name in stored)


# Without native bfloat16, the separate arch's pose_cnn/conv7 kernel gradient comes out
# non-finite in some processes (2026-12-22, Xeon AVX-512: 1 of 3 full runs of this file, 2 of
# 4 fresh-clone `make test`; in one process 3 of 30 calls, with identical weights, inputs and
# loss, and in another two calls in a row, so a second pass does not help): a nondeterministic
# emulated kernel, not this model's arithmetic. Where bfloat16 is native (what
# train.precision auto picks it for) the case is strict.
_EMULATED_BF16 = pytest.mark.xfail(not runtime.native_bf16()[0], strict=False,
                                   reason="emulated bf16 conv backprop-filter is nondeterministic")


@pytest.mark.parametrize("arch, changes", [
    ("combined", {}), ("combined", {"motion_pair": "normalized_difference"}),
    pytest.param("separate", {}, marks=_EMULATED_BF16)])
def test_mixed_bfloat16(bfloat16_policy, arch, changes):
    m = build_model(small(arch, width_multiplier=0.125, **changes), H, W, seed=0)
    assert m.encoder.strided[0].compute_dtype == "bfloat16"
    x = _frames(2, 2)
    with tf.GradientTape() as tape:
        out = m(x, training=True)
        loss = tf.add_n([tf.reduce_mean(d) for d in out["disp"]]
                        + [tf.reduce_mean(out[k]) for k in ("rotation", "translation")]
                        + [tf.reduce_mean(out["intrinsics"]) * 1e-3])
    # The sigmoid / softplus outputs stay float32 (the losses need the precision).
    assert all(d.dtype == tf.float32 for d in out["disp"])
    assert {out[k].dtype for k in ("rotation", "translation", "intrinsics")} == {tf.float32}
    assert out["disp"][0].shape == (2, 2, H, W, 2)
    grads = tape.gradient(loss, m.trainable_variables)
    assert all(g is not None and bool(tf.reduce_all(tf.math.is_finite(tf.cast(g, tf.float32))))
               for g in grads)
    intr = out["intrinsics"].numpy()[0, 0] / [W, H, W, H]
    np.testing.assert_allclose(intr, m.init_intrinsics, atol=2e-2)


# -- model.intrinsics_head=per_sequence ---------------------------------------------------
DATES = ("2011_09_26", "2011_09_28", "2011_09_30")


def per_sequence(arch: str, **changes) -> ModelConfig:
    return small(arch, intrinsics_head="per_sequence", calibration_dates=DATES, **changes)


@pytest.fixture(scope="module")
def per_sequence_models():
    return {arch: build_model(per_sequence(arch), H, W, seed=0)
            for arch in ("combined", "separate")}


def _pixels(raw: np.ndarray) -> np.ndarray:
    """PixelIntrinsics' parametrisation in numpy: raw [..., 4] -> (fx, fy, x0, y0) px."""
    softplus = np.log1p(np.exp(raw[..., :2]))
    return np.concatenate([softplus * [W, H], (0.5 + raw[..., 2:]) * [W, H]], axis=-1)


def test_per_sequence_config_is_checked_when_the_model_is_built():
    with pytest.raises(ValueError, match="needs model.calibration_dates"):
        build_model(small("combined", intrinsics_head="per_sequence"), H, W)
    with pytest.raises(ValueError, match="cannot be combined with model.intrinsics=calibrated"):
        build_model(per_sequence("combined", intrinsics="calibrated",
                                 calibration=(0.5, 1.5, 0.5, 0.5)), H, W)
    with pytest.raises(ValueError, match="lists a date twice"):
        build_model(small("combined", intrinsics_head="per_sequence",
                          calibration_dates=("a", "a")), H, W)
    with pytest.raises(ValueError, match="intrinsics_head must be one of"):
        build_model(small("combined", intrinsics_head="perseq"), H, W)


@pytest.mark.parametrize("arch", ["combined", "separate"])
def test_per_sequence_starts_where_the_fc_group_starts(per_sequence_models, models, arch):
    """Same seed: the same draw of initial intrinsics for every calibration, and every
    other weight identical (the unused FC group still takes its seeds)."""
    m, fc = per_sequence_models[arch], models[arch]
    raw = m.sequence_intrinsics.raw.numpy()
    assert raw.shape == (len(DATES), 4)
    init = np.array(fc.init_intrinsics) * [W, H, W, H]
    np.testing.assert_allclose(_pixels(raw), np.tile(init, (len(DATES), 1)), rtol=1e-5)
    # The FC group's output bias is that draw; its tiny kernel keeps outputs within ~1e-3.
    np.testing.assert_allclose(raw[0], fc.intrinsics_head.out.bias.numpy(), rtol=1e-6)
    x = _frames(2, 3, seed=5)
    np.testing.assert_allclose(m(x)["intrinsics"].numpy() / [W, H, W, H],
                               fc(x)["intrinsics"].numpy() / [W, H, W, H], atol=2e-3)
    shared = {v.path: v.numpy() for v in fc.weights}
    for v in m.weights:
        if v.path in shared:
            np.testing.assert_array_equal(v.numpy(), shared[v.path], err_msg=v.path)
    assert {v.path for v in m.weights} - set(shared) == {"intrinsics/raw"}
    assert m.intrinsics_head.trainable_variables == []        # built, never called


@pytest.mark.parametrize("arch", ["combined", "separate"])
def test_per_sequence_outputs_the_learned_values_per_index(per_sequence_models, arch):
    m = per_sequence_models[arch]
    raw = np.array([[0.1, 0.9, -0.05, 0.02], [0.5, 1.4, 0.03, -0.04], [-0.2, 1.1, 0.0, 0.1]],
                   np.float32)
    old = m.sequence_intrinsics.raw.numpy()
    m.sequence_intrinsics.raw.assign(raw)
    try:
        want = _pixels(raw.astype(np.float64))                       # [C, 4]
        default = want.mean(axis=0)
        x = _frames(5, 3, seed=2)
        # -1 (a date not in the list) and 7 (no such row) get the default; so does None.
        index = tf.constant([2, 0, -1, 1, 7])
        out = m(x, calibration_index=index)["intrinsics"].numpy()    # [B, S, 4]
        expect = np.stack([want[2], want[0], default, want[1], default])
        np.testing.assert_allclose(out, np.repeat(expect[:, None], 2, axis=1), rtol=1e-5)
        np.testing.assert_allclose(m(x)["intrinsics"].numpy(),
                                   np.broadcast_to(default, out.shape), rtol=1e-5)
        mo = m.motion(x[:, 0], x[:, 1], calibration_index=index)["intrinsics"].numpy()
        np.testing.assert_allclose(mo, expect, rtol=1e-5)
        # motion_net (what export runs) gives the default, at the input's size.
        np.testing.assert_allclose(m.motion(x[:, 0], x[:, 1])["intrinsics"].numpy(),
                                   np.broadcast_to(default, (5, 4)), rtol=1e-5)
        per_date, k = m.learned_calibrations()
        assert list(per_date) == list(DATES)
        np.testing.assert_allclose(np.stack(list(per_date.values())), want, rtol=1e-5)
        np.testing.assert_allclose(k, default, rtol=1e-5)
    finally:
        m.sequence_intrinsics.raw.assign(old)


@pytest.mark.parametrize("arch", ["combined", "separate"])
def test_gradients_reach_only_the_indexed_calibrations(per_sequence_models, arch):
    m = per_sequence_models[arch]
    x = _frames(3, 2, seed=8)
    with tf.GradientTape() as tape:
        out = m(x, training=True, calibration_index=tf.constant([0, 2, 0]))
        loss = tf.reduce_sum(out["intrinsics"] * [1.0, -2.0, 0.5, 3.0])
    raw = m.sequence_intrinsics.raw
    grad = tape.gradient(loss, raw).numpy()
    assert np.all(grad[[0, 2]] != 0) and np.all(grad[1] == 0)
    # Sample 0 and 2 use row 0, so its gradient is twice row 2's.
    np.testing.assert_allclose(grad[0], 2 * grad[2], rtol=1e-6)
    groups = m.parameter_groups()
    assert any(v is raw for v in groups["intrinsics"])
    ids = [id(v) for vs in groups.values() for v in vs]
    assert len(ids) == len(set(ids)) == len(m.trainable_variables)
    _assert_every_variable_gets_a_gradient(m)      # no index: the default reaches every row


def test_per_sequence_round_trips_its_config_checkpoint_and_plan(per_sequence_models, tmp_path):
    m = per_sequence_models["combined"]
    clone = STMonoDepth.from_config(m.get_config())
    assert clone.cfg.calibration_dates == DATES and clone.cfg.intrinsics_head == "per_sequence"
    clone.sequence_intrinsics.raw.assign(tf.zeros([len(DATES), 4]))
    path = tf.train.Checkpoint(model=m).save(str(tmp_path / "ckpt"))
    assert "model/sequence_intrinsics/raw/.ATTRIBUTES/VARIABLE_VALUE" in dict(
        tf.train.list_variables(path))
    tf.train.Checkpoint(model=clone).restore(path).assert_existing_objects_matched()
    np.testing.assert_array_equal(clone.sequence_intrinsics.raw.numpy(),
                                  m.sequence_intrinsics.raw.numpy())
    # The plan has no intrinsics FC group (never run) and no layer for the 4 x C table;
    # neither has calibrated mode's.
    plan = architecture_plan(per_sequence("combined"), H, W)
    assert not [s for s in plan if s.part == "intrinsics"]
    assert sum(s.params for s in plan) + 4 * len(DATES) == m.count_params()
    calibrated = small("combined", intrinsics="calibrated", calibration=(0.5, 1.5, 0.5, 0.5))
    assert sum(s.params for s in architecture_plan(calibrated, H, W)) \
        == build_model(calibrated, H, W).count_params()


def test_deconv_formulation_reaches_every_decoder_layer_and_keeps_the_output(models):
    from st_monodepth.layers import Deconv2D
    x = _frames(2, 1)[:, 0]
    reference = models["combined"].depth(x)[0]
    for formulation in ("forward", "transpose"):
        m = build_model(small("combined", deconv_formulation=formulation), H, W, seed=0)
        deconvs = [layer for layer in m._flatten_layers() if isinstance(layer, Deconv2D)]
        assert deconvs and {layer.formulation for layer in deconvs} == {formulation}
        graph = tf.function(lambda t: m.depth(t)).get_concrete_function(
            tf.TensorSpec(x.shape, tf.float32)).graph
        transposed = "Conv2DBackpropInput" in {o.type for o in graph.get_operations()}
        assert transposed is (formulation == "transpose")
        np.testing.assert_allclose(m.depth(x)[0].numpy(), reference.numpy(), atol=1e-5)
    with pytest.raises(ValueError, match=r"model.deconv_formulation must be one of \['auto', "
                                         r"'forward', 'transpose'\], got 'fast'"):
        build_model(small("combined", deconv_formulation="fast"), H, W)

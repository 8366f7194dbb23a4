"""The functional models against the subclassed implementation they replaced
(tests/legacy_model.py, frozen at 0cf9be2): same seeds -> same weights, same outputs, same
loss; old checkpoints load; the summaries list every layer; the paper-size counts.

The legacy decoder's ``keras.layers.Conv2DTranspose`` layers compute with TensorFlow's
transposed-convolution op; the functional decoder's ``Deconv2D`` (same variables) computes the
same maps with forward convolutions where oneDNN is off, and ``SmallMapConv2D`` computes the
convolutions of small maps as matmuls: equal only to float rounding. The exact comparisons
therefore build the legacy model with these two layers in place of Keras' (``pair``), so that
they test the rewrite's wiring, casts and checkpoint layout;
``test_new_layers_equal_keras_layers`` compares with the original layers, to float32
rounding."""
from __future__ import annotations

import dataclasses

import keras
import numpy as np
import pytest
import tensorflow as tf

from st_monodepth import losses
from st_monodepth.config import Config, LossConfig, ModelConfig, root_group
from st_monodepth.layers import Deconv2D, SmallMapConv2D
from st_monodepth.model import build_model, count_parameters

from legacy_model import build_legacy_model

H, W = 32, 64
SMALL = ModelConfig(num_blocks=4, width_multiplier=0.25, fc_units=(32, 16))
# Every wiring the functional rewrite has: flattened codes with and without the 1x1 conv,
# averaged codes, and the separate pose CNN.
VARIANTS = {"combined_flatten": dict(arch="combined"),
            "combined_code_gap": dict(arch="combined", motion_code_channels=8,
                                      motion_features="gap"),
            "combined_code_flatten": dict(arch="combined", motion_code_channels=8),
            "separate": dict(arch="separate"),
            # One scale: Keras returns a one-output model's output unwrapped from its list.
            "separate_one_scale": dict(arch="separate", num_scales=1)}


def _cfg(name: str) -> ModelConfig:
    return dataclasses.replace(SMALL, **VARIANTS[name])


def _frames(batch, frames, seed=0, h=H, w=W):
    return tf.random.stateless_uniform([batch, frames, h, w, 3], seed=[seed, 1])


def _as_legacy_groups(model) -> dict[str, list]:
    """``parameter_groups()`` with each subgroup folded into its parent, in order: the old
    model had no subgroups (intrinsics_code was part of intrinsics)."""
    merged: dict[str, list] = {}
    for group, variables in model.parameter_groups().items():
        merged.setdefault(root_group(group), []).extend(variables)
    return merged


def _perturb_alike(*models, scale=0.3, seed=0):
    """Move all models away from their initialisation by the same noise (relative to each
    variable's spread), so that equal outputs are not an artefact of the near-zero initial
    motion; pairs the variables by position, which must therefore agree."""
    rng = np.random.default_rng(seed)
    for group in zip(*(m.trainable_variables for m in models)):
        shape = group[0].shape
        assert all(v.shape == shape for v in group), [v.path for v in group]
        value = group[0].numpy()
        noise = rng.normal(size=shape).astype(np.float32) * scale * (value.std() + 0.05)
        for v in group:
            v.assign(value + noise)


@pytest.fixture
def legacy_with_deconv2d(monkeypatch):
    """Legacy models built while this fixture is active use ``Deconv2D`` and
    ``SmallMapConv2D`` where they name ``keras.layers.Conv2DTranspose`` and
    ``keras.layers.Conv2D`` (module docstring)."""
    monkeypatch.setattr(keras.layers, "Conv2DTranspose", Deconv2D)
    monkeypatch.setattr(keras.layers, "Conv2D", SmallMapConv2D)


@pytest.fixture(params=list(VARIANTS))
def pair(request, legacy_with_deconv2d):
    """(legacy, new) built with the same seed, then perturbed alike."""
    cfg = _cfg(request.param)
    old, new = build_legacy_model(cfg, H, W, seed=3), build_model(cfg, H, W, seed=3)
    return request.param, old, new


@pytest.mark.parametrize("name", ["combined_flatten", "separate_one_scale"])
def test_new_layers_equal_keras_layers(name):
    """The legacy model as it was frozen (Keras' convolutions and TensorFlow's transposed
    ones) against the functional one: outputs agree to float32 rounding."""
    cfg = _cfg(name)
    old, new = build_legacy_model(cfg, H, W, seed=3), build_model(cfg, H, W, seed=3)
    assert not any(isinstance(layer, (Deconv2D, SmallMapConv2D))
                   for layer in old._flatten_layers())
    assert any(isinstance(layer, SmallMapConv2D) for layer in new._flatten_layers())
    _perturb_alike(old, new)
    x = _frames(2, 3, seed=11)
    a, b = old(x, training=False), new(x, training=False)
    for s, (da, db) in enumerate(zip(a["disp"], b["disp"])):
        np.testing.assert_allclose(db.numpy(), da.numpy(), rtol=1e-5, err_msg=f"disp{s}")
    for key in ("rotation", "translation", "intrinsics"):
        np.testing.assert_allclose(b[key].numpy(), a[key].numpy(), rtol=1e-5, atol=1e-7,
                                   err_msg=key)


def test_same_seed_gives_the_same_initial_weights(pair):
    _, old, new = pair
    assert len(old.trainable_variables) == len(new.trainable_variables)
    for a, b in zip(old.trainable_variables, new.trainable_variables):
        np.testing.assert_array_equal(a.numpy(), b.numpy(), err_msg=f"{a.path} vs {b.path}")
    assert new.init_intrinsics == old.init_intrinsics
    for group, variables in old.parameter_groups().items():
        assert [v.shape for v in _as_legacy_groups(new)[group]] == [v.shape for v in variables]


def test_outputs_equal_the_old_implementation(pair):
    name, old, new = pair
    x = _frames(2, 3, seed=11)
    at_init = float(tf.reduce_max(tf.abs(new(x)["rotation"])))
    _perturb_alike(old, new)
    for offsets in (None, (-1, 1)):
        a, b = old(x, training=False, src_offsets=offsets), new(x, training=False,
                                                                 src_offsets=offsets)
        assert len(b["disp"]) == len(a["disp"]) == new.cfg.num_scales
        for s, (da, db) in enumerate(zip(a["disp"], b["disp"])):
            np.testing.assert_array_equal(db.numpy(), da.numpy(), err_msg=f"disp{s}")
        for key in ("rotation", "translation", "intrinsics"):
            np.testing.assert_array_equal(b[key].numpy(), a[key].numpy(), err_msg=key)
        # Perturbed, the network predicts motion: equality is not "both at the ~0 init".
        assert float(tf.reduce_max(tf.abs(b["rotation"]))) > 5 * at_init
    depth_a, depth_b = old.depth(x[:, 1]), new.depth(x[:, 1])
    assert len(depth_b) == len(depth_a) == new.cfg.num_scales
    for da, db in zip(depth_a, depth_b):
        np.testing.assert_array_equal(db.numpy(), da.numpy())
    # The old motion() ran the encoder once on (t, t') stacked on the batch, the functional
    # motion_net once per frame: the same maths in another batch layout.
    ma, mb = old.motion(x[:, 0], x[:, 2]), new.motion(x[:, 0], x[:, 2])
    for key in ma:
        np.testing.assert_allclose(mb[key].numpy(), ma[key].numpy(), rtol=1e-5, atol=1e-7)


@pytest.mark.parametrize("name", ["combined_code_flatten", "separate"])
def test_mixed_bfloat16_outputs_equal_the_old_implementation(bfloat16_policy, name,
                                                              legacy_with_deconv2d):
    """Under mixed_bfloat16 the casts moved into layers (Concatenate casts the float32
    disparity it passes up; the output layers run in float32): still the same numbers."""
    cfg = _cfg(name)
    old, new = build_legacy_model(cfg, H, W, seed=4), build_model(cfg, H, W, seed=4)
    _perturb_alike(old, new)
    assert new.encoder.strided[0].compute_dtype == "bfloat16"
    x = _frames(2, 3, seed=12)
    a, b = old(x, src_offsets=(-1, 1)), new(x, src_offsets=(-1, 1))
    for da, db in zip(a["disp"], b["disp"]):
        assert db.dtype == tf.float32
        np.testing.assert_array_equal(db.numpy(), da.numpy())
    for key in ("rotation", "translation", "intrinsics"):
        assert b[key].dtype == tf.float32
        np.testing.assert_array_equal(b[key].numpy(), a[key].numpy(), err_msg=key)


def test_loss_on_a_fixed_batch_is_unchanged(pair):
    _, old, new = pair
    _perturb_alike(old, new, seed=1)
    left, right = _frames(2, 3, seed=21), _frames(2, 3, seed=22)
    batch = {"left": left, "right": right, "baseline_m": tf.constant([0.54, 0.54]),
             "intrinsics_gt": tf.constant([[37.0, 61.0, 32.0, 16.0]] * 2)}
    loss_cfg = dataclasses.replace(LossConfig(), num_scales=new.cfg.num_scales)
    results = []
    for m in (old, new):
        with tf.GradientTape() as tape:
            out = m(left, training=True, src_offsets=(-1, 1))
            loss, terms = losses.total_loss(batch, out, loss_cfg)
        results.append((loss, terms, tape.gradient(loss, m.trainable_variables)))
    (la, ta, ga), (lb, tb, gb) = results
    assert np.isfinite(float(la)) and float(la) > 0
    np.testing.assert_allclose(float(lb), float(la), rtol=1e-6)
    for key in ta:
        np.testing.assert_allclose(float(tb[key]), float(ta[key]), rtol=1e-6, err_msg=key)
    for a, b, v in zip(ga, gb, new.trainable_variables):
        np.testing.assert_allclose(b.numpy(), a.numpy(), rtol=1e-5, atol=1e-7, err_msg=v.path)


@pytest.mark.parametrize("name", ["combined_code_flatten", "separate"])
def test_old_checkpoints_load_and_new_ones_keep_the_layout(name, tmp_path,
                                                           legacy_with_deconv2d):
    """A checkpoint of the subclassed model (tf.train.Checkpoint(model=...), as the trainer
    writes) restores into the functional one with nothing left over on either side, and the
    new model writes exactly the old keys (so the optimisers' slots, which follow
    parameter_groups(), line up too)."""
    cfg = _cfg(name)
    old, new = build_legacy_model(cfg, H, W, seed=1), build_model(cfg, H, W, seed=2)
    _perturb_alike(old, seed=5)
    path = tf.train.Checkpoint(model=old).save(str(tmp_path / "old" / "ckpt"))
    status = tf.train.Checkpoint(model=new).restore(path)
    status.assert_consumed()                   # every stored value found its variable
    status.assert_existing_objects_matched()   # what the trainer's resume asserts
    for group, variables in old.parameter_groups().items():
        for a, b in zip(variables, _as_legacy_groups(new)[group]):
            np.testing.assert_array_equal(b.numpy(), a.numpy(), err_msg=f"{group}: {b.path}")
    x = _frames(1, 2, seed=4)
    np.testing.assert_array_equal(new(x)["disp"][0].numpy(), old(x)["disp"][0].numpy())

    new_path = tf.train.Checkpoint(model=new).save(str(tmp_path / "new" / "ckpt"))
    keys = lambda p: {k for k, _ in tf.train.list_variables(p) if k.startswith("model/")}
    assert keys(new_path) == keys(path)
    assert "model/encoder/block1_conv_s2/_kernel/.ATTRIBUTES/VARIABLE_VALUE" in keys(path)


def test_the_networks_are_functional_and_share_weights():
    m = build_model(_cfg("combined_code_flatten"), H, W, seed=0)
    for net in (m.depth_net, m.motion_net, m.frame_net, m.heads_net):
        assert isinstance(net, keras.Model) and net.__class__.__name__ == "Functional"
    # Any size divisible by 2**num_blocks for depth; the flattened motion path is static.
    assert m.depth_net.inputs[0].shape == (None, None, None, 3)
    assert [tuple(i.shape) for i in m.motion_net.inputs] == [(None, H, W, 3)] * 2
    for h, w in ((H, W), (48, 96), (16, 160)):
        disps = m.depth_net(tf.zeros([1, h, w, 3]))
        assert [tuple(d.shape) for d in disps] == [(1, h // 2 ** s, w // 2 ** s, 2)
                                                    for s in range(SMALL.num_scales)]
    # One set of encoder weights: the motion net's encoder layers are the depth net's.
    depth_layers = {id(layer) for layer in m.depth_net.layers}
    encoder = [layer for layer in m.motion_net.layers if layer.name.startswith("block")]
    assert len(encoder) == 2 * SMALL.num_blocks + SMALL.num_blocks   # convs + ReLUs
    assert all(id(layer) in depth_layers for layer in encoder)
    counts = count_parameters(m)
    assert m.depth_net.count_params() == counts["encoder"] + counts["decoder"]
    assert m.motion_net.count_params() == counts["encoder"] + counts["heads"]
    # A static-size depth net on the same layers gives the same disparities.
    x = _frames(1, 1)[:, 0]
    static = m.wire_depth_net(H, W)
    assert static.outputs[0].shape == (None, H, W, 2)
    np.testing.assert_array_equal(static(x)[0].numpy(), m.depth_net(x)[0].numpy())
    with pytest.raises(ValueError, match="cannot be wired for 64x64"):
        m.wire_motion_net(64, 64)
    sep = build_model(_cfg("separate"), H, W, seed=0)
    assert sep.frame_net is None and sep.motion_net.inputs[0].shape == (None, None, None, 3)
    assert sep.motion_net.count_params() == count_parameters(sep)["pose_cnn"] \
        + count_parameters(sep)["heads"]


def _summary(model: keras.Model) -> str:
    lines = []
    model.summary(line_length=150, print_fn=lambda s, **_: lines.append(s))
    return "\n".join(lines)


@pytest.mark.parametrize("name", ["combined_code_flatten", "separate"])
def test_summaries_list_every_layer_with_its_parameters(name, monkeypatch):
    monkeypatch.setenv("COLUMNS", "160")      # rich cuts the table at the console width
    m = build_model(_cfg(name), H, W, seed=0)
    for net in (m.depth_net, m.motion_net):
        text = _summary(net)
        rows = [line for line in text.splitlines() if line.startswith("│ ") and "(" in line]
        for layer in net.layers:
            row = next((r for r in rows if r.startswith(f"│ {layer.name} (")), None)
            assert row is not None, f"{layer.name} missing from the {net.name} summary"
            if layer.count_params():
                assert f"{layer.count_params():,}" in row, row
        assert f"Total params: {net.count_params():,}" in text
    depth_text = _summary(m.depth_net)
    for part in ("MaxPoolMask", "MaskedUnpool", "Deconv2D", "Rescaling"):
        assert part in depth_text


@pytest.mark.parametrize("arch,total", [("combined", 27_777_778), ("separate", 28_953_378)])
def test_paper_preset_parameter_counts(arch, total):
    cfg = Config.load("paper")
    cfg.model.arch = arch
    m = build_model(cfg.model, 256, 512, seed=cfg.train.seed)
    counts = count_parameters(m)
    assert counts["total"] == m.count_params() == total
    assert m.depth_net.count_params() == counts["encoder"] + counts["decoder"] == 26_180_296
    motion = counts["heads"] + (counts["encoder"] if arch == "combined" else counts["pose_cnn"])
    assert m.motion_net.count_params() == motion

"""The depth / egomotion / intrinsics network of Chen et al. (IROS 2021), combined and separate,
as Keras functional models behind one wrapper (contract: docs/design.md).

Two architectures share the depth encoder-decoder (st_monodepth/networks/depth.py) and the
three fully connected groups (st_monodepth/networks/motion.py):

* ``combined`` (the paper's Fig. 2/3): the depth encoder is also the pose/intrinsics encoder.
  The FC groups read the codes of the target t and a source t' (the bottleneck flattened, or
  globally averaged with ``motion_features: gap``, optionally through the 1x1 conv
  ``motion_code``), concatenated; with ``motion_pair: normalized_difference`` each code is
  layer-normalised and their normalised difference joins them.
* ``separate`` (the paper's baseline): a 7-layer SfMLearner-style CNN on the channel-stacked
  pair (t, t') feeds the FC groups (its global-average-pooled output, ``C_pose`` features).

The functional models, all wired on the same layers (so they share every weight):

* ``depth_net``: ``image [N, H, W, 3] -> [disp_0, ..., disp_{S-1}]``, any H, W divisible by
  ``2**num_blocks``.
* ``motion_net``: ``[image_t, image_src]`` (each ``[N, H, W, 3]``) -> dict ``rotation``,
  ``translation``, ``intrinsics`` of ``T_src_to_t``. The combined one runs the depth
  encoder's layers on both frames; with ``motion_features: flatten`` its inputs have the
  static training size (the FC groups' input width depends on it).
* combined only, what ``call`` uses so that the encoder runs once per frame: ``frame_net``
  (``image -> {"disp": [...], "code": [N, D]}``) and ``heads_net``
  (``[pair_features [N, 2D], image] -> motion dict``, ``[N, 3D]`` with ``motion_pair:
  normalized_difference``; ``image`` only gives the size the intrinsics are in pixels of).

The intrinsics come from the intrinsics FC group (``model.intrinsics_head: fc``, the paper),
from the calibration (``model.intrinsics: calibrated``) or from one learned K per drive date
(``intrinsics_head: per_sequence``; ``call`` / ``motion`` take the samples'
``calibration_index``, docs/architecture.md).

``STMonoDepth`` keeps the subclassed model's contract: the ``[B, F, H, W, 3]`` call with the
temporal-order inversion, ``depth`` / ``motion`` for export, ``parameter_groups``, the config
round trip, and the checkpoint keys (the layers hang off the same attributes as before, see
``networks.common.LayerGroup``). All convolutions and hidden FC layers are He-initialised
for ReLU with the fan-in they really see; the output layers run in float32 under mixed
precision. Every op has an XLA kernel and a LiteRT builtin (no argmax pooling, no scatter).
"""
from __future__ import annotations

import dataclasses

import keras
import numpy as np
import tensorflow as tf

from .accounting import (LayerSpec, architecture_plan, count_parameters, flops_breakdown,
                         forward_gflops, motion_feature_width, profiled_flops)
from .config import PARAMETER_GROUPS, ModelConfig, scaled_widths
from .geometry import rotation_matrix as _rotation_matrix
from .layers import GradientScale, SmallMapConv2D, set_conv_gradients, set_deconv_formulation
from .networks.common import (ARCHS, MOTION_FEATURES, Seeds, he, softplus_inverse, validate,
                              validate_motion)
from .networks.depth import DepthDecoder, DepthEncoder, wire_depth_net as _wire_depth_net
from .networks.motion import (CalibratedIntrinsics, FCGroup, NormalizedDifference,
                              PixelIntrinsics, PoseCNN, SequenceIntrinsics, code_norm)

__all__ = ["STMonoDepth", "build_model", "count_parameters", "forward_gflops",
           "flops_breakdown", "architecture_plan", "motion_feature_width", "profiled_flops",
           "LayerSpec", "ARCHS", "MOTION_FEATURES", "PARAMETER_GROUPS"]


def _as_list(outputs) -> list:
    """A functional model's list output as a list: Keras unwraps a one-element list, which
    ``num_scales: 1`` gives."""
    return list(outputs) if isinstance(outputs, (list, tuple)) else [outputs]


def _dim(x: tf.Tensor, axis: int):
    """Static size of an axis if known, else the dynamic one (keeps reshapes shape-inferable)."""
    static = x.shape[axis]
    return static if static is not None else tf.shape(x)[axis]


@keras.saving.register_keras_serializable(package="st_monodepth")
class STMonoDepth(keras.Model):
    """Depth, egomotion and intrinsics from monocular frames (contract: docs/design.md).

    ``model(left [B, F, H, W, 3], training=..., src_offsets=...)`` -> dict:

    * ``disp``: ``num_scales`` tensors ``[B, F, H/2^s, W/2^s, 2]`` float32, channel 0 ``D^l``,
      1 ``D^r``, fractions of the width in ``(0, max_disparity)``.
    * ``rotation`` ``[B, S, 3]`` (axis-angle, rad), ``translation`` ``[B, S, 3]`` (m) of
      ``T_src_to_t`` and ``intrinsics`` ``[B, S, 4]`` (fx, fy, x0, y0 in pixels of the input
      size), float32, for the S = F - 1 pairs (frame 0, frame s).

    The encoder and decoder run once on all B*F frames; ``depth`` and ``motion`` (used by
    export) run ``depth_net`` and ``motion_net``. H and W must be divisible by
    ``2**num_blocks``; the model is built for ``(height, width)`` but runs at any such size
    (intrinsics follow the input size), except the combined arch's motion path with
    ``motion_features: flatten``, which needs the training size. Every variable exists once
    the constructor returns (wiring the functional models builds the layers).
    """

    def __init__(self, cfg: ModelConfig, height: int, width: int, seed: int | None = 0,
                 **kwargs):
        super().__init__(**kwargs)
        validate(cfg, height, width)
        validate_motion(cfg)
        self.cfg = dataclasses.replace(cfg)
        self.height, self.width, self.seed = int(height), int(width), seed
        self.arch = cfg.arch
        # The construction order fixes which seed each initialiser gets (networks.common.Seeds).
        seeds = Seeds(seed)
        n = cfg.num_blocks
        widths = scaled_widths(cfg.encoder_widths, cfg.width_multiplier, n)
        kernels = tuple(cfg.encoder_kernels[:n])
        self.encoder = DepthEncoder(widths, kernels, seeds, name="encoder")
        self.decoder = DepthDecoder(widths, kernels, cfg.num_scales, cfg.max_disparity, seeds,
                                    init_disparity=cfg.init_disparity, name="decoder")
        self.pose_cnn = None
        if cfg.arch == "separate":
            self.pose_cnn = PoseCNN(cfg.pose_cnn_widths, cfg.pose_cnn_kernels, seeds,
                                    name="pose_cnn")
        self.motion_reduce = None
        if cfg.arch == "combined" and cfg.motion_code_channels > 0:
            self.motion_reduce = SmallMapConv2D(
                cfg.motion_code_channels, 1, activation="relu", kernel_initializer=he(seeds),
                name="motion_code")
        self.init_intrinsics = _draw_initial_intrinsics(cfg, seed)   # fractions of W, H
        fx, fy, x0, y0 = self.init_intrinsics
        intr_bias = [*softplus_inverse([fx, fy]), x0 - 0.5, y0 - 0.5]
        # The pose outputs start at ~1e-2 of a unit-variance layer, i.e. ~1e-4 rad and 1e-3 m
        # with the default scales; the intrinsics at ~1e-3 around the drawn values.
        self.translation_head = FCGroup(cfg.fc_units, 3, 1e-2, None, seeds,
                                        scale=cfg.translation_scale,
                                        activation=cfg.fc_activation, name="translation")
        self.rotation_head = FCGroup(cfg.fc_units, 3, 1e-2, None, seeds,
                                     scale=cfg.rotation_scale,
                                     activation=cfg.fc_activation, name="rotation")
        self.intrinsics_head = FCGroup(cfg.fc_units, 4, 1e-3, intr_bias, seeds,
                                       activation=cfg.fc_activation, name="intrinsics")
        self.pixel_intrinsics = PixelIntrinsics(name="intrinsics")
        # Calibrated mode never calls the intrinsics group, so it has no variables; it is still
        # constructed so that every other layer gets the same seed in both modes.
        self.calibrated_intrinsics = (CalibratedIntrinsics(cfg.calibration, name="intrinsics")
                                      if cfg.intrinsics == "calibrated" else None)
        # per_sequence never calls the FC group either (constructed above for the same
        # reason); its K per calibration starts at the FC group's bias, so fc and per_sequence
        # runs of one seed start from the same intrinsics.
        self.sequence_intrinsics = (
            SequenceIntrinsics(len(cfg.calibration_dates), intr_bias, name="intrinsics")
            if cfg.intrinsics_head == "per_sequence" else None)
        self.code_pool = self.pair_features = self.code_norm = None
        if cfg.arch == "combined":
            self.code_pool = (keras.layers.Flatten(name="motion_flatten")
                              if cfg.motion_features == "flatten" else
                              keras.layers.GlobalAveragePooling2D(name="motion_gap"))
            if cfg.motion_pair == "normalized_difference":
                self.code_norm = code_norm()
                self.pair_features = NormalizedDifference(name="motion_features")
            else:
                self.pair_features = keras.layers.Concatenate(name="motion_features")

        set_conv_gradients(self, cfg.conv_gradients)
        set_deconv_formulation(self, cfg.deconv_formulation)
        self.depth_net = self.wire_depth_net()
        self.motion_net = self.wire_motion_net(*self._motion_size())
        self.frame_net = self.heads_net = None
        if cfg.arch == "combined":
            self.frame_net = self._wire_frame_net()
            self.heads_net = self._wire_heads_net()
        self.built = True

    # -- the functional models ---------------------------------------------------------------
    def wire_depth_net(self, height: int | None = None, width: int | None = None) -> keras.Model:
        """A functional depth network on this model's layers (shared weights). ``depth_net``
        is the one with any input size; a static size gives concrete shapes in summaries."""
        validate(self.cfg, height, width)
        return _wire_depth_net(self.encoder, self.decoder, height, width, name="depth_net")

    def wire_motion_net(self, height: int | None = None,
                        width: int | None = None) -> keras.Model:
        """A functional motion network ``[image_t, image_src] -> {rotation, translation,
        intrinsics}`` on this model's layers (``motion_net`` uses ``_motion_size()``)."""
        validate(self.cfg, height, width)
        if self._fixed_size() and (height, width) != (self.height, self.width):
            raise ValueError(f"the combined motion network with motion_features='flatten' "
                             f"reads a flattened bottleneck of a {self.height}x{self.width} "
                             f"input; it cannot be wired for {height}x{width}")
        image_t = keras.Input((height, width, 3), name="image_t")
        image_src = keras.Input((height, width, 3), name="image_src")
        if self.pose_cnn is None:
            codes = [self._frame_code(self.encoder.encode(x, with_masks=False)[0])
                     for x in (image_t, image_src)]
            features = self.pair_features(codes)
        else:
            features = self.pose_cnn.features(image_t, image_src)
        return keras.Model([image_t, image_src], self._motion_outputs(features, image_t),
                           name="motion_net")

    def _wire_frame_net(self) -> keras.Model:
        image = keras.Input((*self._motion_size(), 3), name="image")
        latent, masks = self.encoder.encode(image)
        depth_in, motion_in = (
            latent if share == 1.0 else GradientScale(share, name=key)(latent)
            for key, share in (("depth_gradient_to_encoder", self.cfg.depth_gradient_to_encoder),
                               ("motion_gradient_to_encoder",
                                self.cfg.motion_gradient_to_encoder)))
        outputs = {"disp": self.decoder.decode(depth_in, masks),
                   "code": self._frame_code(motion_in)}
        return keras.Model(image, outputs, name="frame_net")

    def _wire_heads_net(self) -> keras.Model:
        features = keras.Input((motion_feature_width(self.cfg, self.height, self.width),),
                               name="pair_features")
        image = keras.Input((None, None, 3), name="image")
        return keras.Model([features, image], self._motion_outputs(features, image),
                           name="heads_net")

    def _frame_code(self, latent):
        """``[N, h, w, C]`` bottleneck -> ``[N, D]`` per-frame code for the FC groups."""
        if self.motion_reduce is not None:
            latent = self.motion_reduce(latent)
        code = self.code_pool(latent)
        return code if self.code_norm is None else self.code_norm(code)

    def _motion_outputs(self, features, image) -> dict:
        return {"rotation": self.rotation_head.predict(features),
                "translation": self.translation_head.predict(features),
                "intrinsics": self._intrinsics(features, image)}

    def _intrinsics(self, features, image):
        """K of the functional models: per_sequence gives its default (they take no
        calibration index; ``call`` / ``motion`` look the sample's K up instead)."""
        if self.calibrated_intrinsics is not None:
            return self.calibrated_intrinsics(features, image)
        if self.sequence_intrinsics is not None:
            return self.sequence_intrinsics(features, image)
        return self.pixel_intrinsics(self.intrinsics_head.predict(features), image)

    def _sequence_lookup(self, out: dict, image, calibration_index) -> dict:
        """per_sequence with an index: ``out`` with each sample's K in ``intrinsics``
        (``[N, 4]``, or ``[N, S, 4]``: one K for all of a sample's pairs); else ``out``."""
        if self.sequence_intrinsics is None or calibration_index is None:
            return out
        intr = out["intrinsics"]
        k = self.sequence_intrinsics(intr, image, calibration_index=calibration_index)
        if len(intr.shape) == 3:
            k = tf.broadcast_to(k[:, None], tf.shape(intr))
        return {**out, "intrinsics": k}

    def _fixed_size(self) -> bool:
        """Whether the motion path only works at the training size (flattened codes)."""
        return self.arch == "combined" and self.cfg.motion_features == "flatten"

    def _motion_size(self) -> tuple:
        return (self.height, self.width) if self._fixed_size() else (None, None)

    # -- the contract ----------------------------------------------------------------------
    def depth(self, images, training=None):
        """``images [N, H, W, 3]`` -> list of ``num_scales`` disparities ``[N, H/2^s, W/2^s, 2]``."""
        self._check_images(images)
        return _as_list(self.depth_net(images, training=training))

    def motion(self, image_t, image_src, training=None, calibration_index=None):
        """``image_t``, ``image_src`` ``[N, H, W, 3]`` -> dict ``rotation`` ``[N, 3]``,
        ``translation`` ``[N, 3]``, ``intrinsics`` ``[N, 4]`` (pixels of the input size) of
        ``T_src_to_t``. ``calibration_index`` (int ``[N]``, per_sequence only): each pair's
        calibration; without it per_sequence gives its default K."""
        for images in (image_t, image_src):
            self._check_images(images)
            self._check_motion_size(images)
        out = dict(self.motion_net([image_t, image_src], training=training))
        return self._sequence_lookup(out, image_t, calibration_index)

    def call(self, left, training=None, src_offsets=None, calibration_index=None):
        """``src_offsets`` (the data's frame offsets of the sources, e.g. ``(-1, 1)``): pairs
        with a later source are fed to the motion heads in temporal order, (t', t), and the
        predicted ``T_t_to_src`` is inverted. The heads then always predict motion forward
        in time, so a constant-velocity bias is learnable; fed in the given order, the t-1 and
        t+1 motions have opposite signs and the head's initial best guess is no motion.

        ``calibration_index`` (int ``[B]``, the batch key of that name; per_sequence only):
        the sample's calibration, whose K all its pairs get; None (or an index outside the
        list) gives the default K. The other heads ignore it."""
        if len(left.shape) != 5:
            raise ValueError(f"model input must be [B, F, H, W, 3], got shape {left.shape}")
        if left.shape[1] is not None and left.shape[1] < 2:
            raise ValueError(f"model input needs F >= 2 frames (target + sources), "
                             f"got F={left.shape[1]}")
        b, f = tf.shape(left)[0], _dim(left, 1)
        height, width = _dim(left, 2), _dim(left, 3)
        s = f - 1
        frames = tf.reshape(left, [-1, height, width, 3])                  # [B*F, H, W, 3]
        self._check_images(frames)

        later = [bool(o > 0) for o in src_offsets] if src_offsets is not None else [False] * s
        if len(later) != s:
            raise ValueError(f"{len(later)} src_offsets for {s} source frames")
        swap = tf.reshape(tf.constant(later), [1, s, 1])

        def ordered(x):
            """[B, F, ...] per-frame values -> (current, previous) per pair, [B, S, ...]."""
            target = tf.repeat(x[:, :1], s, axis=1)
            src = x[:, 1:]
            sw = tf.reshape(swap, [1, s] + [1] * (len(x.shape) - 2))
            return tf.where(sw, src, target), tf.where(sw, target, src)

        if self.pose_cnn is None:
            self._check_motion_size(frames)
            per_frame = self.frame_net(frames, training=training)
            disps, code = _as_list(per_frame["disp"]), per_frame["code"]  # code [B*F, D]
            d = code.shape[-1]
            cur, prev = ordered(tf.reshape(code, [b, f, d]))              # [B, S, D]
            features = self.pair_features([tf.reshape(cur, [-1, d]),
                                           tf.reshape(prev, [-1, d])])     # [B*S, 2D | 3D]
            out = self.heads_net([features, frames], training=training)
        else:
            disps = _as_list(self.depth_net(frames, training=training))
            cur, prev = ordered(left)                                     # [B, S, H, W, 3]
            flat = lambda x: tf.reshape(x, [-1, height, width, 3])
            out = self.motion_net([flat(cur), flat(prev)], training=training)
        out = {k: tf.reshape(v, [b, s, v.shape[-1]]) for k, v in out.items()}
        if any(later):
            # The heads predicted T_t_to_src for these pairs: invert (R, t) -> (R^T, -R^T t).
            rot, trans = out["rotation"], out["translation"]
            rot_t = tf.linalg.matrix_transpose(_rotation_matrix(rot))
            inv_trans = -tf.linalg.matvec(rot_t, trans)
            sw = tf.broadcast_to(swap, tf.shape(rot))
            out["rotation"] = tf.where(sw, -rot, rot)
            out["translation"] = tf.where(sw, inv_trans, trans)
        out = self._sequence_lookup(out, frames, calibration_index)
        out["disp"] = [tf.reshape(d, [b, f, _dim(d, 1), _dim(d, 2), 2]) for d in disps]
        return out

    def _check_images(self, images):
        if len(images.shape) != 4 or images.shape[-1] != 3:
            raise ValueError(f"images must be [N, H, W, 3], got shape {images.shape}")
        n = self.cfg.num_blocks
        factor = 2 ** n
        bad = [f"{name} {size}" for name, size in (("height", images.shape[1]),
                                                    ("width", images.shape[2]))
               if size is not None and size % factor != 0]
        if bad:
            raise ValueError(f"input {' and '.join(bad)} not divisible by 2**num_blocks = "
                             f"2**{n} = {factor}")

    def _check_motion_size(self, images):
        """The flattened codes fix the motion path's input size: say so, naming the sizes."""
        if not self._fixed_size():
            return
        h, w = images.shape[1], images.shape[2]
        if h is None or w is None:
            raise ValueError("motion_features='flatten' needs static input sizes")
        f = 2 ** self.cfg.num_blocks
        want = (self.height // f, self.width // f)
        if (h // f, w // f) != want:
            raise ValueError(f"the FC groups read a flattened {want} bottleneck (input "
                             f"{self.height}x{self.width}); got a {(h // f, w // f)} one: "
                             "resize inputs to the training size (the exported model does)")

    # -- bookkeeping -----------------------------------------------------------------------
    def parameter_groups(self) -> dict[str, list]:
        """Trainable variables per group (the trainer's per-group learning-rate multipliers).
        The disparity prediction layers belong to the decoder."""
        # The output bias is the K every pair shares; the rest makes K depend on the pair.
        # intrinsics_code comes first: when both groups share a setting, one optimiser holds
        # the head's variables in their original order (checkpoints of earlier runs restore).
        head = self.intrinsics_head.trainable_variables
        bias = self.intrinsics_head.out.bias if head else None
        groups = {"encoder": list(self.encoder.trainable_variables),
                  "decoder": list(self.decoder.trainable_variables),
                  "translation": list(self.translation_head.trainable_variables),
                  "rotation": list(self.rotation_head.trainable_variables),
                  "intrinsics_code": [v for v in head if v is not bias],
                  "intrinsics": [v for v in head if v is bias]}
        if self.sequence_intrinsics is not None:   # the same group: its lr options apply
            groups["intrinsics"] += list(self.sequence_intrinsics.trainable_variables)
        if self.motion_reduce is not None:   # shared by the three FC groups: its own group
            groups["motion_code"] = list(self.motion_reduce.trainable_variables)
        if self.pose_cnn is not None:
            groups["pose_cnn"] = list(self.pose_cnn.trainable_variables)
        return groups

    def learned_calibrations(self) -> tuple[dict[str, np.ndarray], np.ndarray] | None:
        """per_sequence: ``({date: K}, default K)``, each K float32 ``[4]`` = (fx, fy, x0, y0)
        in pixels of the training size, the default being what a date not in
        ``calibration_dates`` gets; None for the other heads."""
        if self.sequence_intrinsics is None:
            return None
        size = tf.constant([self.width, self.height], tf.float32)
        rows = self.sequence_intrinsics.table(size).numpy()
        return dict(zip(self.cfg.calibration_dates, rows[:-1])), rows[-1]

    def get_config(self):
        cfg = {k: list(v) if isinstance(v, tuple) else v
               for k, v in dataclasses.asdict(self.cfg).items()}
        return {"cfg": cfg, "height": self.height, "width": self.width, "seed": self.seed,
                "name": self.name}

    @classmethod
    def from_config(cls, config):
        config = dict(config)
        cfg = ModelConfig(**{k: tuple(v) if isinstance(v, list) else v
                             for k, v in config.pop("cfg").items()})
        return cls(cfg, **config)


def _draw_initial_intrinsics(cfg: ModelConfig, seed: int | None) -> tuple[float, ...]:
    """The paper initialises the intrinsics randomly: fx/W, fy/H, x0/W, y0/H uniform in the
    configured ranges, from a generator seeded by ``seed`` (train.seed)."""
    rng = np.random.default_rng(seed)
    return tuple(float(rng.uniform(lo, hi)) for lo, hi in
                 (cfg.init_fx_range, cfg.init_fy_range, cfg.init_x0_range, cfg.init_y0_range))


def build_model(cfg: ModelConfig, height: int, width: int, seed: int | None = 0) -> STMonoDepth:
    """Build (and create the variables of) the network for ``height x width`` inputs.

    ``seed`` fixes every initialiser and the random initial intrinsics (pass train.seed).
    Raises ``ValueError`` if H or W is not divisible by ``2**cfg.num_blocks``.
    """
    validate(cfg, height, width)
    return STMonoDepth(cfg, height, width, seed=seed, name=f"st_monodepth_{cfg.arch}")

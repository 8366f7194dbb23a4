"""One typed configuration for the whole pipeline.

``Config`` is a tree of dataclasses (``data``, ``model``, ``loss``, ``train``). It is loaded
from a preset in ``experiments/configs/`` or any YAML file, overridden from the command line
with ``section.key=value`` strings, and written back to ``RUN/config.yaml`` so that a run can
always be reproduced from its own folder. Every default lives here and nowhere else.
"""
from __future__ import annotations

import dataclasses
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal, get_args, get_origin, get_type_hints

import yaml

from .errors import STError

PRESET_DIR = Path(__file__).resolve().parent.parent / "experiments" / "configs"

# The closed sets of names. Each is written once, here; the tuples are what the rest of the
# package (command-line choices, the bench, validation) imports.
Arch = Literal["combined", "separate"]
MotionFeatures = Literal["flatten", "gap"]
MotionPair = Literal["concat", "normalized_difference"]
FcActivation = Literal["relu", "leaky_relu"]
IntrinsicsMode = Literal["learned", "calibrated"]
IntrinsicsHead = Literal["fc", "per_sequence"]
LrSchedule = Literal["constant", "exponential", "step"]
Precision = Literal["auto", "float32", "mixed_bfloat16"]
OnNonFinite = Literal["stop", "skip"]
Strategy = Literal["default", "mirrored", "multiworker"]
TemporalInvalid = Literal["masked", "unwarped"]
# How the stride-1 convolutions compute their gradients (st_monodepth.layers, "Gradients as
# forward convolutions"): "auto" = "forward" without a GPU where TensorFlow's oneDNN ops are off.
ConvGradients = Literal["auto", "forward", "tensorflow"]
# How the decoder's transposed convolutions compute (st_monodepth.layers, "Transposed
# convolutions"): "auto" = TensorFlow's transposed convolution in graphs that run its oneDNN
# kernels (oneDNN ops on, not compiled by XLA), the forward-convolution form elsewhere.
DeconvFormulation = Literal["auto", "forward", "transpose"]
# Whose kernels XLA's CPU convolutions and matmuls run: oneDNN's or XLA's own
# (runtime.set_xla_kernels). Not on/off: YAML reads those as booleans.
XlaKernels = Literal["auto", "onednn", "xla"]
# The model's parameter groups (``STMonoDepth.parameter_groups``): the keys of
# train.lr_multipliers, lr_multiplier_steps, lr_start_steps and group_beta_1. "motion_code"
# (the combined arch's optional 1x1 conv shared by the three FC groups) and "pose_cnn"
# (separate) exist only when the model has them. "intrinsics_code" is the intrinsics FC
# group's hidden layers and output kernel, through which K varies from pair to pair;
# "intrinsics" is then its output bias (the K every pair shares) and per_sequence's K.
ParameterGroup = Literal["encoder", "decoder", "pose_cnn", "motion_code", "translation",
                         "rotation", "intrinsics", "intrinsics_code"]
# A group an option does not name takes its parent's setting, so {intrinsics: 30} alone
# still sets the whole intrinsics FC group.
GROUP_PARENTS: dict[str, str] = {"intrinsics_code": "intrinsics"}
ARCHS: tuple[str, ...] = get_args(Arch)
MOTION_FEATURES: tuple[str, ...] = get_args(MotionFeatures)
MOTION_PAIRS: tuple[str, ...] = get_args(MotionPair)
FC_ACTIVATIONS: tuple[str, ...] = get_args(FcActivation)
INTRINSICS_MODES: tuple[str, ...] = get_args(IntrinsicsMode)
INTRINSICS_HEADS: tuple[str, ...] = get_args(IntrinsicsHead)
LR_SCHEDULES: tuple[str, ...] = get_args(LrSchedule)
PRECISIONS: tuple[str, ...] = get_args(Precision)
ON_NONFINITE: tuple[str, ...] = get_args(OnNonFinite)
STRATEGIES: tuple[str, ...] = get_args(Strategy)
CONV_GRADIENTS: tuple[str, ...] = get_args(ConvGradients)
DECONV_FORMULATIONS: tuple[str, ...] = get_args(DeconvFormulation)
XLA_KERNELS: tuple[str, ...] = get_args(XlaKernels)
PARAMETER_GROUPS: tuple[str, ...] = get_args(ParameterGroup)
# The order of the predicted intrinsics vector [..., 4] everywhere (docs/design.md,
# conventions): pixels of the image the vector refers to. Here rather than in geometry.py so
# that the TensorFlow-free modules (evaluation, predictors, inference) can name them.
INTRINSICS_NAMES = ("fx", "fy", "x0", "y0")


def root_group(group: str) -> str:
    """The group ``group`` is part of at the top (itself if it has no parent)."""
    while group in GROUP_PARENTS:
        group = GROUP_PARENTS[group]
    return group


def group_setting(settings: dict, group: str, default):
    """``settings[group]`` (one of train's per-group dicts), else the nearest named parent's
    (GROUP_PARENTS), else ``default``."""
    while group not in settings and group in GROUP_PARENTS:
        group = GROUP_PARENTS[group]
    return settings.get(group, default)


@dataclass
class DataConfig:
    height: int = 256                 # working resolution, pixels
    width: int = 512
    # Temporal neighbours t' of each target frame t, as frame offsets within the drive.
    src_offsets: tuple[int, ...] = (-1, 1)
    # Colour augmentation (identical for every view of a sample).
    augment_color: bool = True
    augment_prob: float = 0.5
    gamma_range: tuple[float, float] = (0.8, 1.2)
    brightness_range: tuple[float, float] = (0.5, 2.0)
    color_range: tuple[float, float] = (0.8, 1.2)
    # Horizontal flip with stereo swap. Off by default: a flip maps x0 to W - x0, so with
    # learned intrinsics half the batches would ask for a different principal point.
    augment_flip: bool = False
    num_parallel_calls: int = 2
    shuffle_buffer: int = 512
    cache: str = ""                   # "" = none, "memory", or a directory for a file cache
    skip_unreadable: bool = False     # skip (and count) unreadable samples instead of failing


@dataclass
class ModelConfig:
    arch: Arch = "combined"           # "combined" (shared encoder) or "separate" (pose CNN)
    # Encoder widths per block (each block halves the resolution); the decoder mirrors them.
    encoder_widths: tuple[int, ...] = (32, 64, 128, 256, 512, 512, 512)
    encoder_kernels: tuple[int, ...] = (7, 5, 3, 3, 3, 3, 3)
    width_multiplier: float = 1.0
    num_blocks: int = 7               # use the first num_blocks entries of the lists above
    num_scales: int = 4               # disparity outputs at 1, 1/2, 1/4, 1/8
    max_disparity: float = 0.3        # sigmoid output scaled to this fraction of image width
    # Initial disparity (fraction of width; 0.02 is ~15 m on a KITTI-like camera). Starting at
    # the sigmoid's midpoint (0.15, i.e. ~2 m) puts the stereo warp far outside the bilinear
    # sampler's basin and the disparity collapsed to a constant on the cpu preset.
    init_disparity: float = 0.02
    fc_units: tuple[int, ...] = (512, 512)   # hidden widths of each of the three FC groups
    # How the FC groups read the two frames' latent codes (combined arch): "flatten" keeps the
    # bottleneck's spatial layout (a yaw shifts image content sideways, which a global
    # average nearly erases: the pose head learned no rotation with "gap"); optionally
    # reduced to motion_code_channels by a 1x1 conv first (0 = keep all channels).
    motion_features: MotionFeatures = "flatten"
    motion_code_channels: int = 0
    # How the FC groups see the pair (combined arch). "concat": the two codes side by side.
    # "normalized_difference": each code layer-normalised (no learned scale or shift), and
    # beside them the layer-normalised difference code_t - code_t'. The difference then has
    # unit size down to codes that differ by ~1e-4 of their size, so the encoder cannot hide
    # the pair's motion from the heads by shrinking its bottleneck
    # (results/motion_code_collapse).
    motion_pair: MotionPair = "concat"
    # Hidden activation of the three FC groups (the paper names ReLU for the decoder only).
    # With ReLU, whole groups died: every hidden unit of the rotation group zero on every
    # pair, so its output was its bias (results/motion_code_collapse).
    fc_activation: FcActivation = "relu"
    # Combined arch, training only: the share of the depth decoder's gradient that reaches the
    # shared encoder through the bottleneck (1 = the plain sum of the losses, 0 = the encoder
    # learns from the motion heads only), and the same for the FC groups' gradient through
    # the code. Measured on the narrow camera, the FC groups' own gradient is what collapses
    # the code to one answer for every pair; a motion share <= 0.1 prevented that but cost
    # the demo's trajectory (results/motion_code_collapse).
    depth_gradient_to_encoder: float = 1.0
    motion_gradient_to_encoder: float = 1.0
    # How the stride-1 convolutions on large maps compute their input and kernel gradients:
    # "forward" as forward convolutions (custom gradients, the same values), "tensorflow" with
    # TensorFlow's Conv2DBackpropInput / Conv2DBackpropFilter, "auto" = "forward" on a
    # machine without a GPU whose TensorFlow oneDNN ops are off (those two kernels run at a
    # third of Conv2D's speed there; docs/architecture.md). Forward values never change.
    conv_gradients: ConvGradients = "auto"
    # How the decoder's transposed convolutions compute; the outputs are the same to float
    # rounding. "auto" takes the forward form in graphs XLA compiles, which never run oneDNN's
    # kernels and compute a stride-2 transposed convolution with a slow generic loop (the cpu
    # preset's step 1.09-1.20x faster in float32 on a bf16-native AMD EPYC; the demo over
    # eight seeds per form decided it, results/xla_deconv), and TensorFlow's transposed
    # convolution in graphs that run oneDNN's kernels. "forward" / "transpose" force one.
    deconv_formulation: DeconvFormulation = "auto"
    pose_cnn_widths: tuple[int, ...] = (16, 32, 64, 128, 256, 256, 256)   # "separate" only
    pose_cnn_kernels: tuple[int, ...] = (7, 5, 3, 3, 3, 3, 3)
    rotation_scale: float = 0.01      # radians per unit of the rotation FC output
    translation_scale: float = 0.1    # metres per unit of the translation FC output
    # Intrinsics head: fx = softplus(a) * W, fy = softplus(b) * H, x0 = (0.5 + c) * W, ...
    # The initial values are drawn uniformly from these ranges (fractions of W or H), as the
    # paper initialises them randomly; seeded by train.seed.
    init_fx_range: tuple[float, float] = (0.4, 0.9)
    init_fy_range: tuple[float, float] = (1.2, 2.6)
    init_x0_range: tuple[float, float] = (0.4, 0.6)
    init_y0_range: tuple[float, float] = (0.4, 0.6)
    # "learned": the paper's method, K predicted by the intrinsics group. "calibrated": K from
    # the dataset's calibration (a documented option for calibrated rigs, not the paper's
    # method); the trainer fills `calibration` = (fx/W, fy/H, x0/W, y0/H) from the data.
    intrinsics: IntrinsicsMode = "learned"
    calibration: tuple[float, ...] = ()
    # What learns K in "learned" mode. "fc": the paper's intrinsics FC group, K per frame
    # pair. "per_sequence" (Fang et al., ICRA 2022; not the paper's method): one learnable K
    # per calibration, i.e. per KITTI drive date, listed in calibration_dates (index i = the
    # i-th date; the trainer fills it with the training split's sorted dates). A date not in
    # the list gets the mean of the learned entries (docs/architecture.md).
    intrinsics_head: IntrinsicsHead = "fc"
    calibration_dates: tuple[str, ...] = ()


@dataclass
class LossConfig:
    alpha: float = 0.85               # SSIM vs L1 mix of the photometric term (eq. 4)
    lambda_p: float = 1.0             # stereo photometric, both directions
    lambda_te: float = 1.0            # temporal photometric
    lambda_lr: float = 1.0            # left-right disparity consistency
    lambda_r: float = 0.1             # edge-aware smoothness (divided by 2**scale)
    num_scales: int = 4               # scales used by every term, the temporal one included
    min_depth_m: float = 0.1          # projected depth clamp (numerical safety)
    max_depth_m: float = 200.0
    # Steps of stereo-only training before the temporal term switches on (0 = from the start)
    # and the steps over which its weight then ramps linearly to lambda_te.
    temporal_start_step: int = 0
    temporal_ramp_steps: int = 0
    # Temporal pixels whose warp leaves the source image (or goes behind its camera):
    # "masked" averages over the valid pixels only, which is 0 when none is valid, so a K
    # that throws every pixel out of the image silences the term; "unwarped" averages over
    # every pixel and counts an invalid one at its error against the unwarped source. On the
    # demo's three seeds "unwarped" gave better depth and fx but a worse mean t_ate
    # (results/temporal_validity), so the presets keep "masked".
    temporal_invalid: TemporalInvalid = "masked"


@dataclass
class TrainConfig:
    batch_size: int = 4               # global batch (split across replicas)
    steps: int = 100_000
    learning_rate: float = 1e-3       # paper: 1e-3, "gradually decreased"
    lr_schedule: LrSchedule = "exponential"
    lr_decay_rate: float = 0.5        # exponential: lr * rate ** (step / lr_decay_steps)
    lr_decay_steps: int = 50_000
    warmup_steps: int = 0             # linear warm-up from 0
    beta_1: float = 0.9
    beta_2: float = 0.99
    clip_global_norm: float = 0.0     # 0 = no clipping
    # Learning-rate multipliers of parameter groups (PARAMETER_GROUPS); missing groups use
    # their parent's (GROUP_PARENTS), else 1.
    lr_multipliers: dict[ParameterGroup, float] = field(default_factory=dict)
    # Steps during which a group's multiplier holds (missing groups: all steps); after them
    # the group learns at 1x. E.g. {encoder: 600} with lr_multipliers {encoder: 0.3}: a slow
    # encoder only until the intrinsics start (measured on the demo's data in
    # results/motion_code_collapse; it kept neither x0.3's depth nor the preset's trajectory).
    lr_multiplier_steps: dict[ParameterGroup, int] = field(default_factory=dict)
    # Steps during which a group is frozen (learning rate 0), e.g. {intrinsics: 800}: the
    # intrinsics only get a useful gradient once the pose head predicts rotation, and drift
    # along the loss's flat directions before that.
    lr_start_steps: dict[ParameterGroup, int] = field(default_factory=dict)
    # Adam's beta_1 per group (missing groups use beta_1). The intrinsics get a gradient whose
    # sign is mostly noise (the focal length's signal is weak, eq. 9); a longer momentum
    # average lets its small mean show through.
    group_beta_1: dict[ParameterGroup, float] = field(default_factory=dict)
    # "auto" (bfloat16 where the device has it natively, see runtime.py), "float32" or
    # "mixed_bfloat16".
    precision: Precision = "auto"
    seed: int = 0
    log_every: int = 50
    image_every: int = 500            # TensorBoard disparity images
    val_every: int = 500
    val_batches: int = 8
    checkpoint_every: int = 1000
    keep_checkpoints: int = 3
    # "stop" (keep the last good checkpoint) or "skip" the batch; anything else is refused at
    # load, since a misspelt value must not silently mean "stop".
    on_nonfinite: OnNonFinite = "stop"
    strategy: Strategy = "default"
    # multiworker: how long a task waits for every task of TF_CONFIG to join before it names
    # the missing ones and exits (hosts of a cluster job rarely start within the same minute).
    cluster_timeout_s: float = 600.0
    jit_compile: bool = False         # compile the train step with XLA
    # With jit_compile: "onednn" runs XLA's CPU convolutions and matmuls as oneDNN calls, "xla"
    # on XLA's own kernels. "auto": oneDNN where TensorFlow's own oneDNN ops are on (x86 with
    # AVX512-VNNI, AVX512-BF16 or AMX) and there is no GPU; measured there 1.09x (float32) and
    # 1.13x (bf16) faster for the cpu preset's step, and over eight demo seeds no worse
    # (results/xla_onednn). Applied once per process, before its first XLA compilation.
    xla_kernels: XlaKernels = "auto"
    # Steps the intrinsics self-diagnosis averages the predicted rotations over
    # (st_monodepth/observability.py): RUN/observability.json and the verdict_* log fields.
    observability_window: int = 200


@dataclass
class Config:
    data: DataConfig = field(default_factory=DataConfig)
    model: ModelConfig = field(default_factory=ModelConfig)
    loss: LossConfig = field(default_factory=LossConfig)
    train: TrainConfig = field(default_factory=TrainConfig)

    # -- serialisation -------------------------------------------------------------------
    def to_dict(self) -> dict[str, Any]:
        def plain(v):
            if isinstance(v, tuple):
                return [plain(x) for x in v]
            if isinstance(v, dict):
                return {k: plain(x) for k, x in v.items()}
            return v
        return {s.name: {k: plain(v) for k, v in dataclasses.asdict(getattr(self, s.name)).items()}
                for s in dataclasses.fields(self)}

    def to_yaml(self) -> str:
        return yaml.safe_dump(self.to_dict(), sort_keys=False)

    def save(self, path: str | os.PathLike) -> None:
        """Write atomically so a crash never leaves half a config in a run folder."""
        from .rundir import atomic_write_text
        atomic_write_text(path, self.to_yaml())

    @classmethod
    def from_dict(cls, d: dict[str, Any] | None) -> "Config":
        if d is not None and not isinstance(d, dict):
            raise ConfigError(f"a config must be a mapping of sections, got {d!r:.80}")
        d = dict(d or {})
        cfg = cls()
        sections = {s.name for s in dataclasses.fields(cls)}
        unknown = set(d) - sections
        if unknown:
            raise ConfigError(f"unknown config section(s) {sorted(unknown)}; "
                              f"expected some of {sorted(sections)}")
        for name, values in d.items():
            section = getattr(cfg, name)
            if values is None:
                continue
            if not isinstance(values, dict):
                raise ConfigError(f"config section '{name}' must be a mapping, got {values!r}")
            for key, value in values.items():
                _set_field(section, name, key, value)
        _check_combinations(cfg)
        return cfg

    @classmethod
    def load(cls, name_or_path: str | os.PathLike) -> "Config":
        """Load a preset name (``paper``, ``cpu``) or a YAML file path."""
        path = resolve_preset(name_or_path)
        try:
            text = path.read_text(encoding="utf-8")
        except UnicodeDecodeError as e:
            raise ConfigError(f"{path}: not a text file (byte {e.start} is not UTF-8)") from None
        try:
            d = yaml.safe_load(text)
        except yaml.YAMLError as e:
            raise ConfigError(f"{path}: not valid YAML: {e}") from None
        try:
            return cls.from_dict(d)
        except ConfigError as e:
            raise ConfigError(f"{path}{_line_of(text, str(e))}: {e}") from None

    def override(self, assignments: list[str] | tuple[str, ...]) -> "Config":
        """Apply ``section.key=value`` strings in place (value parsed as YAML); returns self."""
        for a in assignments:
            if "=" not in a or "." not in a.split("=", 1)[0]:
                raise ConfigError(f"override '{a}' is not of the form section.key=value")
            lhs, rhs = a.split("=", 1)
            section_name, key = lhs.strip().split(".", 1)
            if section_name not in {s.name for s in dataclasses.fields(self)}:
                raise ConfigError(f"override '{a}': unknown section '{section_name}'")
            try:
                value = yaml.safe_load(rhs) if rhs.strip() else ""
            except yaml.YAMLError as e:
                raise ConfigError(f"override '{a}': cannot parse value: {e}") from e
            _set_field(getattr(self, section_name), section_name, key.strip(), value)
        _check_combinations(self)
        return self


class ConfigError(STError, ValueError):
    """A configuration file or override that does not fit the schema."""


def resolve_preset(name_or_path: str | os.PathLike) -> Path:
    p = Path(name_or_path)
    if p.suffix in (".yaml", ".yml") or p.exists():
        if not p.exists():
            raise ConfigError(f"config file {p} does not exist")
        return p
    preset = PRESET_DIR / f"{name_or_path}.yaml"
    if not preset.exists():
        names = sorted(x.stem for x in PRESET_DIR.glob("*.yaml"))
        raise ConfigError(f"no preset named '{name_or_path}' (available: {names}) and no such file")
    return preset


def _line_of(text: str, message: str) -> str:
    """``:LINE`` of the ``section.key`` a config error names (first quoted or leading
    ``section.key`` of ``message``) in the YAML ``text``, or "" if it cannot be found."""
    try:
        root = yaml.compose(text)
    except yaml.YAMLError:
        return ""
    if not isinstance(root, yaml.MappingNode):
        return ""
    for sec_key, sec_value in root.value:
        if not isinstance(sec_value, yaml.MappingNode):
            continue
        for key, _ in sec_value.value:
            name = f"{sec_key.value}.{key.value}"
            if message.startswith((name + ":", name + " ", name + ".")) or f"'{name}'" in message:
                return f":{key.start_mark.line + 1}"
    return ""


def _check_combinations(cfg: Config) -> None:
    """Refuse settings that are each valid but contradict each other (after a whole file or
    override list is applied, so the order of the keys does not matter)."""
    m = cfg.model
    if m.intrinsics_head == "per_sequence" and m.intrinsics == "calibrated":
        raise ConfigError("model.intrinsics_head: 'per_sequence' learns K, but "
                          "model.intrinsics: 'calibrated' takes K from the calibration; "
                          "use model.intrinsics=learned with per_sequence, or "
                          "model.intrinsics_head=fc with calibrated")
    check_shared_encoder_options(m)


def check_shared_encoder_options(m: ModelConfig) -> None:
    """The options that act on the shared encoder: ``model.*_gradient_to_encoder`` must be
    >= 0 and, unless 1, need it; so does ``model.motion_pair`` other than concat (it reads
    two frames' codes)."""
    for key, what in (("depth_gradient_to_encoder", "the depth decoder's"),
                      ("motion_gradient_to_encoder", "the FC groups'")):
        share = float(getattr(m, key))
        if not share >= 0.0:
            raise ConfigError(f"model.{key} must be >= 0 (the share of {what} gradient that "
                              f"reaches the encoder), got {getattr(m, key)}")
        if share != 1.0 and m.arch != "combined":
            raise ConfigError(f"model.{key}={share} needs arch combined: with arch "
                              f"{m.arch!r} the depth encoder is not shared")
    if m.motion_pair != "concat" and m.arch != "combined":
        raise ConfigError(f"model.motion_pair={m.motion_pair!r} needs arch combined: with arch "
                          f"{m.arch!r} the FC groups read the pose CNN's features, not two "
                          f"frames' codes")


def _set_field(section: Any, section_name: str, key: str, value: Any) -> None:
    hints = get_type_hints(type(section))
    if key not in hints:
        raise ConfigError(f"unknown key '{section_name}.{key}'; known keys: {sorted(hints)}")
    setattr(section, key, _coerce(hints[key], value, f"{section_name}.{key}"))


def _coerce(tp: Any, value: Any, where: str) -> Any:
    origin = get_origin(tp)
    try:
        if origin is tuple:
            args = get_args(tp)
            if not isinstance(value, (list, tuple)):
                value = [value]
            if len(args) == 2 and args[1] is Ellipsis:
                return tuple(_coerce(args[0], v, where) for v in value)
            if len(value) != len(args):
                raise ConfigError(f"{where}: expected {len(args)} values, got {value!r}")
            return tuple(_coerce(a, v, where) for a, v in zip(args, value))
        if origin is Literal:
            allowed = get_args(tp)
            if value not in allowed:
                raise ConfigError(f"{where}: {value!r} is not one of {list(allowed)}")
            return value
        if origin is dict:
            if not isinstance(value, dict):
                raise ConfigError(f"{where}: expected a mapping, got {value!r}")
            kt, vt = get_args(tp)
            return {_coerce(kt, str(k), f"{where} key"): _coerce(vt, v, f"{where}.{k}")
                    for k, v in value.items()}
        if tp is bool:
            if isinstance(value, bool):
                return value
            raise ConfigError(f"{where}: expected true/false, got {value!r}")
        if tp is int:
            if isinstance(value, bool) or (isinstance(value, float) and not value.is_integer()):
                raise ConfigError(f"{where}: expected an integer, got {value!r}")
            return int(value)
        if tp is float:
            if isinstance(value, bool):
                raise ConfigError(f"{where}: expected a number, got {value!r}")
            return float(value)
        if tp is str:
            if isinstance(value, (int, float)) and not isinstance(value, bool):
                # YAML reads 2011_09_26 as the integer 20110926: refuse rather than guess.
                raise ConfigError(f"{where}: expected text, got the number {value!r}; quote "
                                  "it (YAML reads an unquoted 2011_09_26 as 20110926)")
            return "" if value is None else str(value)
    except (TypeError, ValueError) as e:
        if isinstance(e, ConfigError):
            raise
        raise ConfigError(f"{where}: cannot use {value!r}: {e}") from e
    return value


def scaled_widths(widths: tuple[int, ...], multiplier: float, count: int) -> tuple[int, ...]:
    """Channel widths after the width multiplier (at least 4 channels each)."""
    if count > len(widths):
        raise ConfigError(f"num_blocks={count} but only {len(widths)} widths are configured")
    return tuple(max(4, int(round(w * multiplier))) for w in widths[:count])

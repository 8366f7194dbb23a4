import pytest
import yaml

from st_monodepth.config import (ARCHS, CONV_GRADIENTS, DECONV_FORMULATIONS, FC_ACTIVATIONS,
                                 GROUP_PARENTS, INTRINSICS_HEADS, INTRINSICS_MODES, LR_SCHEDULES,
                                 MOTION_FEATURES, MOTION_PAIRS, ON_NONFINITE, PRECISIONS,
                                 STRATEGIES, Config, ConfigError, group_setting, resolve_preset)


def test_presets_load_and_differ():
    paper, cpu = Config.load("paper"), Config.load("cpu")
    assert (paper.data.height, paper.data.width) == (256, 512)
    assert paper.train.batch_size == 4 and paper.train.beta_2 == 0.99
    assert cpu.data.height * cpu.data.width < paper.data.height * paper.data.width
    assert cpu.model.width_multiplier < paper.model.width_multiplier


def test_yaml_round_trip(tmp_path):
    cfg = Config.load("cpu").override(["train.lr_multipliers={intrinsics: 3.0}",
                                       "data.src_offsets=[-2, 2]"])
    path = tmp_path / "c.yaml"
    cfg.save(path)
    again = Config.load(path)
    assert again == cfg
    assert again.data.src_offsets == (-2, 2)
    assert again.train.lr_multipliers == {"intrinsics": 3.0}


def test_overrides_are_typed():
    cfg = Config().override(["train.learning_rate=1e-4", "model.arch=separate",
                             "data.augment_flip=true", "train.steps=10"])
    assert cfg.train.learning_rate == pytest.approx(1e-4)
    assert isinstance(cfg.train.steps, int) and cfg.train.steps == 10
    assert cfg.model.arch == "separate" and cfg.data.augment_flip is True


@pytest.mark.parametrize("bad, message", [
    ("train.nope=1", "unknown key 'train.nope'"),
    ("nope.x=1", "unknown section 'nope'"),
    ("train.steps=1.5", "expected an integer"),
    ("data.augment_flip=3", "expected true/false"),
    ("learning_rate=1", "section.key=value"),
    ("model.init_fx_range=[1, 2, 3]", "expected 2 values"),
    ("model.motion_gradient_to_encoder=-0.1", "model.motion_gradient_to_encoder must be >= 0"),
])
def test_bad_overrides_name_the_problem(bad, message):
    with pytest.raises(ConfigError, match=message.replace("[", r"\[")):
        Config().override([bad])


def test_unknown_preset_lists_the_available_ones():
    with pytest.raises(ConfigError, match="available"):
        resolve_preset("no_such_preset")


def test_unknown_section_in_yaml(tmp_path):
    p = tmp_path / "bad.yaml"
    p.write_text("trian:\n  steps: 3\n")
    with pytest.raises(ConfigError, match="unknown config section"):
        Config.load(p)


@pytest.mark.parametrize("key, allowed", [
    ("model.arch", ARCHS), ("model.motion_features", MOTION_FEATURES),
    ("model.motion_pair", MOTION_PAIRS), ("model.fc_activation", FC_ACTIVATIONS),
    ("model.intrinsics", INTRINSICS_MODES), ("model.intrinsics_head", INTRINSICS_HEADS),
    ("train.lr_schedule", LR_SCHEDULES), ("train.precision", PRECISIONS),
    ("train.on_nonfinite", ON_NONFINITE), ("train.strategy", STRATEGIES),
    ("model.conv_gradients", CONV_GRADIENTS),
    ("model.deconv_formulation", DECONV_FORMULATIONS),
])
def test_closed_choices_are_checked_when_set(key, allowed):
    for value in allowed:
        section, name = key.split(".")
        assert getattr(getattr(Config().override([f"{key}={value}"]), section), name) == value
    with pytest.raises(ConfigError) as e:
        Config().override([f"{key}=nonsense"])
    assert str(e.value) == f"{key}: 'nonsense' is not one of {list(allowed)}"


@pytest.mark.parametrize("key", ["lr_multipliers", "lr_multiplier_steps", "lr_start_steps",
                                 "group_beta_1"])
def test_parameter_group_keys_are_checked_when_set(key):
    value = 2 if key.endswith("_steps") else 0.5
    ok = Config().override([f"train.{key}={{intrinsics: {value}, pose_cnn: {value}}}"])
    assert getattr(ok.train, key) == {"intrinsics": value, "pose_cnn": value}
    with pytest.raises(ConfigError, match=rf"train\.{key} key: 'intrinsic' is not one of "
                                          r"\['encoder', .*'intrinsics', 'intrinsics_code'\]"):
        Config().override([f"train.{key}={{intrinsic: {value}}}"])


def test_a_subgroup_has_its_parents_setting_unless_named():
    assert GROUP_PARENTS == {"intrinsics_code": "intrinsics"}
    assert group_setting({"intrinsics": 30.0}, "intrinsics_code", 1.0) == 30.0
    assert group_setting({"intrinsics": 30.0, "intrinsics_code": 2.0},
                         "intrinsics_code", 1.0) == 2.0
    assert group_setting({"intrinsics_code": 2.0}, "intrinsics", 1.0) == 1.0
    assert group_setting({"intrinsics": 30.0}, "encoder", 1.0) == 1.0


def load_error(tmp_path, text: str):
    """``(path, message)`` of the ConfigError that loading ``text`` from a YAML file raises."""
    p = tmp_path / "bad.yaml"
    p.write_text(text)
    with pytest.raises(ConfigError) as e:
        Config.load(p)
    return p, str(e.value)


def test_a_bad_value_in_a_yaml_file_names_the_file_key_and_line(tmp_path):
    p, error = load_error(tmp_path, "model:\n  arch: combined\ntrain:\n  steps: 3\n"
                                    "  lr_multipliers: {intrinsics: 30, intrinsic: 2}\n")
    assert error.startswith(f"{p}:5: train.lr_multipliers key: 'intrinsic' is not one of")
    p.write_text("model:\n  arch: seperate\n")
    with pytest.raises(ConfigError, match=rf"^{p}:2: model\.arch: 'seperate' is not one of"):
        Config.load(p)
    p.write_text("train:\n  steps: 3\n  stpes: 4\n")
    with pytest.raises(ConfigError, match=rf"^{p}:3: unknown key 'train\.stpes'"):
        Config.load(p)


def test_intrinsics_head_defaults_to_the_papers_fc_group():
    assert INTRINSICS_HEADS == ("fc", "per_sequence")
    for cfg in (Config(), Config.load("paper"), Config.load("cpu")):
        assert cfg.model.intrinsics_head == "fc" and cfg.model.calibration_dates == ()
    cfg = Config().override(["model.intrinsics_head=per_sequence",
                             "model.calibration_dates=['2011_09_26', '2011_09_30']"])
    assert cfg.model.calibration_dates == ("2011_09_26", "2011_09_30")
    assert Config.from_dict(yaml.safe_load(cfg.to_yaml())) == cfg     # dumped quoted
    # Unquoted, YAML reads a date as the integer 20110926: refused, not turned into "20110926".
    with pytest.raises(ConfigError, match=r"model\.calibration_dates: expected text, got the "
                                          r"number 20110926; quote it"):
        Config().override(["model.calibration_dates=[2011_09_26]"])


def test_normalized_difference_needs_the_shared_encoder():
    want = ("model.motion_pair='normalized_difference' needs arch combined: with arch "
            "'separate' the FC groups read the pose CNN's features")
    for order in (["model.arch=separate", "model.motion_pair=normalized_difference"],
                  ["model.motion_pair=normalized_difference", "model.arch=separate"]):
        with pytest.raises(ConfigError, match=want):
            Config().override(order)
    Config().override(["model.arch=separate", "model.fc_activation=leaky_relu"])


def test_per_sequence_with_calibrated_intrinsics_is_refused_at_load(tmp_path):
    want = "model.intrinsics_head: 'per_sequence' learns K, but model.intrinsics: 'calibrated'"
    for order in (["model.intrinsics=calibrated", "model.intrinsics_head=per_sequence"],
                  ["model.intrinsics_head=per_sequence", "model.intrinsics=calibrated"]):
        with pytest.raises(ConfigError, match=want):
            Config().override(order)
    with pytest.raises(ConfigError, match=want):       # one at a time: the second is refused
        Config().override(["model.intrinsics=calibrated"]).override(
            ["model.intrinsics_head=per_sequence"])
    p, error = load_error(tmp_path, "model:\n  intrinsics: calibrated\n  arch: combined\n"
                                    "  intrinsics_head: per_sequence\n")
    assert error.startswith(f"{p}:4: {want}")
    # Each alone, and per_sequence with learned K, are fine.
    Config().override(["model.intrinsics=calibrated", "model.intrinsics_head=fc"])
    Config().override(["model.intrinsics=learned", "model.intrinsics_head=per_sequence"])

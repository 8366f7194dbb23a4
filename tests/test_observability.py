"""The intrinsics verdict: eq. 9's bound, the calibrated thresholds, the trainer's running
self-diagnosis, and the metric-scale warning."""
from __future__ import annotations

import math

import numpy as np
import pytest

from st_monodepth import observability as obs

W, H = 256, 64
K = (150.0, 120.0, 128.0, 32.0)          # fx, fy, x0, y0 pixels at W x H


def _rotations(n, yaw_rms, pitch_rms, seed=0):
    rng = np.random.default_rng(seed)
    r = np.zeros((n, 3))
    # Unit-RMS signs times the wanted RMS: the aggregated value is exact.
    r[:, 0] = pitch_rms * rng.choice([-1.0, 1.0], n)
    r[:, 1] = yaw_rms * rng.choice([-1.0, 1.0], n)
    return r


def test_bound_is_eq_9_and_infinite_without_rotation():
    assert obs.focal_bound(150.0, 256.0, 0.02) == pytest.approx(2 * 150 ** 2 / (256 ** 2 * 0.02))
    assert math.isinf(obs.focal_bound(150.0, 256.0, 0.0))
    # One pair alone bounds the error below f itself exactly at 2 f / size^2.
    r = obs.informative_rotation(150.0, 256.0)
    assert obs.focal_bound(150.0, 256.0, r) == pytest.approx(150.0)


@pytest.mark.parametrize("rel, pairs, want", [
    (0.24, 1000, obs.DETERMINED),          # the demo: fx learned to 1.9 %
    (0.19, 1000, obs.DETERMINED),          # the wide camera
    (0.54, 1000, obs.WEAKLY_DETERMINED),   # the narrow camera: fx 51 % off
    (0.41, 1000, obs.WEAKLY_DETERMINED),   # narrow development runs: fx 4-8 % low, head alive
    (2.25, 1000, obs.NOT_DETERMINED),      # the genuine KITTI drive: fx did not move
    (17.7, 1000, obs.NOT_DETERMINED),      # any fy of these runs
    (0.24, 40, obs.WEAKLY_DETERMINED),     # too few pairs carry the signal
    (0.24, 3, obs.NOT_DETERMINED),
    (math.inf, 1000, obs.NOT_DETERMINED),
])
def test_verdict_on_the_calibration_runs(rel, pairs, want):
    assert obs.verdict(rel, pairs) == want


def test_diagnose_turning_and_straight_footage():
    turning = obs.diagnose_rotations(K, W, H, _rotations(800, yaw_rms=0.02, pitch_rms=0.002))
    assert turning["fx"]["verdict"] == obs.DETERMINED
    assert turning["fx"]["bound_px"] == pytest.approx(2 * 150 ** 2 / (W ** 2 * 0.02))
    assert turning["fx"]["informative_pairs"] == 800
    assert turning["x0"]["verdict"] == obs.DETERMINED and turning["x0"]["rests_on"] == "fx"
    # fy: 2 fy^2 / (H^2 r_x) = 7 fy at 0.002 rad of pitch.
    assert turning["fy"]["verdict"] == obs.NOT_DETERMINED
    assert turning["y0"]["verdict"] == obs.NOT_DETERMINED
    straight = obs.diagnose_rotations(K, W, H, _rotations(800, yaw_rms=0.001, pitch_rms=0.001))
    assert straight["fx"]["verdict"] == obs.NOT_DETERMINED
    assert straight["fx"]["relative_bound"] > 2


def test_self_diagnosis_running_mean_and_restore():
    d = obs.SelfDiagnosis(window_steps=10, pairs_per_step=4, width=W, height=H)
    for step in range(1, 31):
        d.update(step, {"rotation_x_ms": 0.002 ** 2, "rotation_y_ms": 0.02 ** 2,
                        "rotation_x_informative": 0.0, "rotation_y_informative": 1.0})
    assert d.n_pairs() == 40
    rep = d.report(K)
    assert rep["fx"]["r_rad"] == pytest.approx(0.02)
    assert rep["fx"]["informative_pairs"] == 40
    # 40 informative pairs are too few for "determined" (MIN_INFORMATIVE_PAIRS).
    assert rep["fx"]["verdict"] == obs.WEAKLY_DETERMINED
    rec = d.record(K)
    assert rec["verdict_fx"] == obs.WEAKLY_DETERMINED and rec["bound_fy_px"] > 0
    resumed = obs.SelfDiagnosis(window_steps=10, pairs_per_step=4, width=W, height=H)
    resumed.restore(rec, 30)
    assert resumed.report(K) == rep
    with pytest.raises(ValueError, match="observability_window"):
        obs.SelfDiagnosis(0, 4, W, H)


def _feed(d, steps, spread_rad, first=1):
    for step in range(first, first + steps):
        d.update(step, {**dict.fromkeys(obs.SelfDiagnosis.FIELDS, 0.0),
                        obs.SelfDiagnosis.SPREAD_FIELD: spread_rad ** 2})


def test_a_pose_head_that_answers_every_pair_alike_is_reported_after_a_full_window():
    d = obs.SelfDiagnosis(window_steps=10, pairs_per_step=4, width=W, height=H)
    _feed(d, 9, 1e-11)
    assert d.motion_warning() is None                      # not a full window yet
    _feed(d, 1, 1e-11, first=10)
    assert "same rotation for every pair" in d.motion_warning()
    assert d.record(K)["motion_collapsed"] is True
    assert d.record(K)["motion_collapsed_at"] == 10
    _feed(d, 1, 1.5e-3, first=11)                          # one step of a waking head
    assert d.record(K)["motion_collapsed"] is False
    assert d.record(K)["rotation_spread_max"] == pytest.approx(1.5e-3)
    # The earlier collapse stays in the warning, which says the head has moved since.
    assert "up to step 10" in d.motion_warning() and "moved since" in d.motion_warning()
    _feed(d, 10, 1e-11, first=12)                          # its window is past
    assert "has collapsed to a constant" in d.motion_warning()
    assert d.record(K)["motion_collapsed_at"] == 10        # the first collapse is kept
    # One pair per replica has no spread to measure; a log without the field restarts it.
    single = obs.SelfDiagnosis(10, 2, W, H, pairs_per_replica=1)
    _feed(single, 20, 0.0)
    assert single.motion_warning() is None
    # A resumed run counts its window again but remembers the step of the collapse.
    d.restore(d.record(K), 21)
    assert d.max_spread_rad() is None and "up to step 10" in d.motion_warning()
    assert "not measured again yet since the run resumed" in d.motion_warning()
    fresh = obs.SelfDiagnosis(window_steps=10, pairs_per_step=4, width=W, height=H)
    fresh.restore({}, 21)                                  # a log that predates the field
    assert fresh.motion_warning() is None


def test_a_reports_warnings_are_listed_and_summarised():
    report = {"intrinsics_mode": "learned", "parameters": {}, "warning": "fx is not determined",
              "motion_warning": "the pose head predicted the same rotation for every pair"}
    assert obs.report_warnings(report) == [report["warning"], report["motion_warning"]]
    warned = obs.report_warnings(report)
    assert obs.summary_lines(report)[1:] == ["WARNING: " + w for w in warned]
    assert obs.report_warnings({"warning": None}) == []   # reports that predate motion_warning


def test_intrinsics_that_are_no_cameras_are_named_in_a_warning():
    assert obs.implausible_intrinsics_warning([148.7, 123.1, 125.2, 29.1], 256, 64) is None
    assert obs.implausible_intrinsics_warning([148.7, 123.1, 0.0, 64.0], 256, 64) is None
    # The diverged run of results/temporal_validity at step 800.
    msg = obs.implausible_intrinsics_warning([4979.9, 42.0, -8501.1, 36.0], 256, 64)
    assert msg.startswith("the learned intrinsics are not a camera's: x0 = -8501.1 px lies "
                          "outside the image (0 to 256 px). The run has diverged")
    msg = obs.implausible_intrinsics_warning([0.0, 30.0, 125.0, 80.0], 256, 64)
    assert "fx = 0.0 px is not positive" in msg and "y0 = 80.0 px lies outside" in msg
    assert "nan" in obs.implausible_intrinsics_warning([float("nan"), 30, 125, 30], 256, 64)
    report = {"intrinsics_warning": msg, "warning": "fx is not determined"}
    assert obs.report_warnings(report) == [msg, "fx is not determined"]


def test_self_diagnosis_with_no_rotation_logs_none_not_infinity():
    d = obs.SelfDiagnosis(window_steps=5, pairs_per_step=2, width=W, height=H)
    d.update(1, dict.fromkeys(obs.SelfDiagnosis.FIELDS, 0.0))
    rec = d.record(K)
    assert rec["bound_fx_px"] is None and rec["verdict_fx"] == obs.NOT_DETERMINED


def test_warning_only_when_fx_is_not_determined():
    good = obs.diagnose_rotations(K, W, H, _rotations(800, 0.02, 0.002))
    bad = obs.diagnose_rotations(K, W, H, _rotations(800, 0.001, 0.001))
    assert obs.metric_scale_warning(good) is None
    assert obs.metric_scale_warning(obs.calibrated_report(K)) is None
    msg = obs.metric_scale_warning(bad)
    assert "not determined" in msg and "calibrated" in msg


def test_jsonable_drops_infinities():
    assert obs.jsonable({"a": [math.inf, 1.0], "b": np.float32(2.0)}) == {"a": [None, 1.0],
                                                                           "b": 2.0}

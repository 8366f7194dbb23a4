"""Whether the footage determines the intrinsics: eq. 9's bound and one calibrated verdict.

The temporal loss only sees the focal lengths through the rotation-induced flow: a focal error
``δf`` moves a pixel at the image border by about ``δf w² r / (2 f²)`` pixels for a rotation
``r`` (eq. 9 of the paper, per pair). Translation-induced flow scales with depth, which the
network predicts freely, so it carries no focal information of its own; the principal point
(x0, y0) has no bound in the paper and inherits the focal length of the same axis.

Eq. 9 read literally (a one-pixel border shift for one pair) is far too pessimistic: the loss
averages over thousands of pixels and hundreds of pairs. :func:`verdict` therefore compares the
bound, relative to the focal length, with thresholds calibrated on runs of this project
(``docs/observability.md`` lists them):

=====================  ==================  ===============================================
run                    bound / fx (RMS)    what was learned
=====================  ==================  ===============================================
synthetic wide camera  0.19                fx to 4.9 % (0.4 % at 2500 steps)
synthetic KITTI-like   0.23                fx to 2.4 %
``make demo``          0.24                fx to 1.9 %
narrow, development    0.47, 0.51          fx 8.2 / 6.1 % low after 7700 steps, 4.0 % after
                                           9700, pose head alive (self-diagnosed 0.39-0.42)
synthetic narrow       0.54                fx 51 % off (started below the truth)
genuine KITTI drive    2.25                fx did not move (+31 %)
any fy of these        14 - 110            fy 38 - 80 % off
=====================  ==================  ===============================================

hence *determined* up to 0.3 (above every run that learned fx to a few per cent at the
preset's 1800 steps, below the narrow development cameras, whose fx was still 4-8 % low
after four to five times as many),
*weakly determined* up to 1.5 (below the genuine drive that did not move) and *not
determined* beyond. A verdict also needs enough pairs that carry the signal on their own (a
per-pair bound below the focal length itself): a handful of sharp turns in long straight
footage is not "footage that turns".

Units: focal lengths and bounds in pixels at the image size ``width x height`` (pixels);
rotations in radians (axis-angle, camera frame: x right, y down, z forward, so ``r_y`` is the
yaw and ``r_x`` the pitch).
"""
from __future__ import annotations

import collections
import math
from typing import Any, Sequence

import numpy as np

from .config import INTRINSICS_NAMES

REPORT_FILE = "observability.json"   # in the run folder, written when training ends

DETERMINED = "determined"
WEAKLY_DETERMINED = "weakly determined"
NOT_DETERMINED = "not determined"
CALIBRATED = "calibrated"          # K taken from the calibration, nothing to determine
VERDICTS = (DETERMINED, WEAKLY_DETERMINED, NOT_DETERMINED, CALIBRATED)

# Thresholds on bound / focal length (RMS aggregation); see the module docstring.
DETERMINED_BELOW = 0.3
WEAKLY_BELOW = 1.5
# Pairs whose own bound is below the focal length (|r| >= 2 f / size²) needed for each verdict.
MIN_INFORMATIVE_PAIRS = {DETERMINED: 100, WEAKLY_DETERMINED: 10}

# RMS spread of the predicted rotation over a step's pairs below which the pose head answers
# every pair alike (the largest of a window's steps must stay below it). In training, cpu
# preset, batches of 4 pairs (results/motion_code_collapse): the narrow camera, whose motion
# code collapsed, 3e-7 rad by step 250 and 1e-9 by 450; the wide camera, which learned, dips
# to 2.9e-6 near step 300 before its pose head wakes (1.7e-2 at 700). After training, on test
# pairs: 8e-12 (narrow) against 1.5e-3 / 2.3e-3 rad (KITTI-like / wide).
COLLAPSED_SPREAD_RAD = 1e-8

# Which focal length and rotation axis each parameter's verdict rests on: (focal, axis index
# in the axis-angle vector, image size it is divided by).
_SOURCES = {"fx": ("fx", 1, "width"), "fy": ("fy", 0, "height"),
            "x0": ("fx", 1, "width"), "y0": ("fy", 0, "height")}


def weakest(verdicts: Sequence[str]) -> str:
    """The least determined of several verdicts (e.g. one per drive)."""
    order = (NOT_DETERMINED, WEAKLY_DETERMINED, DETERMINED, CALIBRATED)
    return min(verdicts, key=order.index)


def focal_bound(f: float, size: float, r: float) -> float:
    """Eq. 9: ``δf < 2 f² / (size² r)`` pixels; ``inf`` for no rotation (f undetermined)."""
    return 2.0 * f ** 2 / (size ** 2 * r) if r > 1e-15 else math.inf


def informative_rotation(f: float, size: float) -> float:
    """The rotation (rad) above which one pair bounds the focal error below ``f`` itself."""
    return 2.0 * f / size ** 2


def verdict(relative_bound: float, informative_pairs: int | None = None) -> str:
    """The verdict for a focal length whose eq. 9 bound is ``relative_bound`` x its value.

    ``informative_pairs`` (pairs that each carry the rotation signal, see
    :func:`informative_rotation`) caps the verdict when given; None skips that check.
    """
    if not math.isfinite(relative_bound) or relative_bound < 0:
        return NOT_DETERMINED
    enough = lambda level: (informative_pairs is None
                            or informative_pairs >= MIN_INFORMATIVE_PAIRS[level])
    if relative_bound <= DETERMINED_BELOW and enough(DETERMINED):
        return DETERMINED
    if relative_bound <= WEAKLY_BELOW and enough(WEAKLY_DETERMINED):
        return WEAKLY_DETERMINED
    return NOT_DETERMINED


def diagnose(intrinsics: Sequence[float], width: float, height: float,
             rms_rotation: Sequence[float], n_pairs: int,
             informative_pairs: Sequence[int] | None = None) -> dict[str, dict[str, Any]]:
    """Bound and verdict per parameter from aggregated rotations.

    Args:
        intrinsics: ``(fx, fy, x0, y0)`` pixels at ``width x height`` (learned ones for a
            self-diagnosis, the calibration for a check against ground truth).
        rms_rotation: ``(r_x, r_y)`` RMS pitch and yaw over the pairs, rad.
        n_pairs: pairs the RMS is over.
        informative_pairs: ``(n_x, n_y)`` pairs whose pitch / yaw alone is informative for
            fy / fx (:func:`informative_rotation`); None to skip that check.

    Returns:
        ``{"fx"|"fy"|"x0"|"y0": {bound_px, relative_bound, r_rad, informative_pairs,
        n_pairs, verdict, rests_on}}``; ``relative_bound`` is the focal bound over the focal
        length for every parameter (the principal point inherits its axis's focal verdict).
    """
    k = dict(zip(INTRINSICS_NAMES, (float(v) for v in intrinsics)))
    sizes = {"width": float(width), "height": float(height)}
    out: dict[str, dict[str, Any]] = {}
    for name, (focal, axis, size_name) in _SOURCES.items():
        f, size, r = k[focal], sizes[size_name], float(rms_rotation[axis])
        bound = focal_bound(f, size, r)
        rel = bound / abs(f) if f else math.inf
        n_inf = None if informative_pairs is None else int(informative_pairs[axis])
        out[name] = {"bound_px": bound, "relative_bound": rel, "r_rad": r,
                     "informative_pairs": n_inf, "n_pairs": int(n_pairs),
                     "verdict": verdict(rel, n_inf), "rests_on": focal}
    return out


def diagnose_rotations(intrinsics: Sequence[float], width: float, height: float,
                       rotations: np.ndarray) -> dict[str, dict[str, Any]]:
    """:func:`diagnose` from per-pair ``[M, 3]`` axis-angle rotations (rad)."""
    r = np.asarray(rotations, dtype=np.float64).reshape(-1, 3)
    if r.shape[0] == 0:
        raise ValueError("no rotations given")
    fx, fy = float(intrinsics[0]), float(intrinsics[1])
    rms = np.sqrt(np.mean(r[:, :2] ** 2, axis=0))                  # (r_x, r_y)
    n_x = int(np.sum(np.abs(r[:, 0]) >= informative_rotation(fy, height)))
    n_y = int(np.sum(np.abs(r[:, 1]) >= informative_rotation(fx, width)))
    return diagnose(intrinsics, width, height, rms, r.shape[0], (n_x, n_y))


def calibrated_report(intrinsics: Sequence[float]) -> dict[str, dict[str, Any]]:
    """The report of a run whose K comes from the calibration (``model.intrinsics=calibrated``)."""
    return {name: {"bound_px": None, "relative_bound": None, "r_rad": None,
                   "informative_pairs": None, "n_pairs": 0, "verdict": CALIBRATED,
                   "rests_on": "calibration", "value": float(v)}
            for name, v in zip(INTRINSICS_NAMES, intrinsics)}


def metric_scale_warning(report: dict[str, dict[str, Any]]) -> str | None:
    """A one-line warning when metric depth rests on an fx the footage did not determine."""
    v = report.get("fx", {}).get("verdict")
    if v in (DETERMINED, CALIBRATED, None):
        return None
    rel = report["fx"].get("relative_bound")
    detail = f" (eq. 9 bound {rel:.0%} of fx)" if rel is not None and math.isfinite(rel) else ""
    return (f"fx is {v} by the training footage{detail}: metric depth and translation "
            "(z = B fx / d) may carry the same relative error as fx. Train on footage with "
            "turns, or use model.intrinsics=calibrated with the rig's calibration.")


def implausible_intrinsics_warning(intrinsics: Sequence[float], width: float,
                                   height: float) -> str | None:
    """A one-line warning when a learned ``(fx, fy, x0, y0)`` (pixels at ``width x height``)
    is no camera's: a principal point outside the image, or a focal length that is not
    positive. No lens used for such footage has its principal point outside the frame; a
    learned one there has diverged (the cpu preset's K once went to x0 = -8500 px within 25
    steps, results/temporal_validity), and the run's depth, pose and eq. 9 verdicts then
    mean nothing."""
    k = dict(zip(INTRINSICS_NAMES, (float(v) for v in intrinsics)))
    problems = [f"{n} = {k[n]:.1f} px is not positive" for n in ("fx", "fy")
                if not k[n] > 0]
    problems += [f"{n} = {k[n]:.1f} px lies outside the image (0 to {size:g} px)"
                 for n, size in (("x0", width), ("y0", height)) if not 0.0 <= k[n] <= size]
    if not problems:
        return None
    return ("the learned intrinsics are not a camera's: " + "; ".join(problems) + ". The run "
            "has diverged: do not use its depth or egomotion. Train again with a lower "
            "intrinsics learning rate (train.lr_multipliers) or another train.seed, or use "
            "model.intrinsics=calibrated with the rig's calibration.")


THRESHOLDS_TEXT = (f"determined: eq. 9 bound <= {DETERMINED_BELOW:g} x the focal length and >= "
                   f"{MIN_INFORMATIVE_PAIRS[DETERMINED]} informative pairs; weakly determined: "
                   f"<= {WEAKLY_BELOW:g} x and >= {MIN_INFORMATIVE_PAIRS[WEAKLY_DETERMINED]} "
                   "pairs; not determined otherwise (calibrated on this project's runs, "
                   "docs/observability.md)")


class SelfDiagnosis:
    """The trainer's running view of the rotation signal, from the *predicted* rotations.

    Keeps running means of the per-step mean-square pitch and yaw and of the fraction of
    informative pairs over about the last ``window_steps`` steps (a mean while fewer steps
    have passed, an exponential average after), so the verdict reflects what the pose head
    predicts now, not its silent first steps. ``pairs_per_step``: global batch x sources;
    ``pairs_per_replica``: the pairs one replica's spread is over (default: all of them).

    Also the rotation's spread over each step's pairs (:data:`SPREAD_FIELD`), to tell a pose
    head that answers every pair alike (:meth:`motion_warning`). That test takes the largest
    spread of the last ``window_steps`` steps, not a running mean: a mean of the variance
    remembers the first steps' random answers for thousands of steps.
    """

    FIELDS = ("rotation_x_ms", "rotation_y_ms", "rotation_x_informative",
              "rotation_y_informative")
    SPREAD_FIELD = "rotation_spread_ms"
    STEP_FIELDS = FIELDS + (SPREAD_FIELD,)      # what :meth:`update` reads from a train step

    def __init__(self, window_steps: int, pairs_per_step: int, width: int, height: int,
                 pairs_per_replica: int | None = None):
        if window_steps < 1:
            raise ValueError(f"train.observability_window must be >= 1, got {window_steps}")
        self.window, self.pairs_per_step = int(window_steps), int(pairs_per_step)
        self.pairs_per_replica = int(pairs_per_step if pairs_per_replica is None
                                     else pairs_per_replica)
        self.width, self.height = int(width), int(height)
        self.values = dict.fromkeys(self.FIELDS, 0.0)
        self.steps = 0
        # This window's per-step spreads (variance, rad²); a resumed run starts it again.
        self.spreads: collections.deque[float] = collections.deque(maxlen=self.window)
        # The first step at which a full window had collapsed. Kept after the head moves
        # again: on the cameras of make intrinsics-recovery a head that collapsed mid-run
        # moved again only slightly, too late to pin fx (results/motion_code_collapse).
        self.collapsed_at: int | None = None

    def update(self, step: int, stats: dict[str, float]) -> None:
        """``stats``: this step's values of :attr:`FIELDS` and, optionally, of
        :data:`SPREAD_FIELD` (the train step's terms)."""
        self.steps = int(step)
        k = min(max(self.steps, 1), self.window)
        for name in self.FIELDS:
            self.values[name] += (float(stats[name]) - self.values[name]) / k
        if self.SPREAD_FIELD in stats:
            self.spreads.append(float(stats[self.SPREAD_FIELD]))
            if self.collapsed_at is None and self.motion_collapsed():
                self.collapsed_at = self.steps

    def max_spread_rad(self) -> float | None:
        """The largest RMS rotation spread over a step's pairs in the window (rad); None
        before the first step."""
        return math.sqrt(max(max(self.spreads), 0.0)) if self.spreads else None

    def motion_collapsed(self) -> bool:
        """Whether, over a full window, the predicted rotation was the same for every pair of
        a step (needs >= 2 pairs per replica to be measurable)."""
        return (self.pairs_per_replica >= 2 and len(self.spreads) == self.window
                and self.max_spread_rad() < COLLAPSED_SPREAD_RAD)

    def motion_warning(self) -> str | None:
        """The warning text when :meth:`motion_collapsed` now or at an earlier step of this
        run (:attr:`collapsed_at`), else None."""
        if self.collapsed_at is None:
            return None
        spread = self.max_spread_rad()
        if self.motion_collapsed():
            what = (f"the pose head predicted the same rotation for every pair (at most "
                    f"{spread:.1e} rad apart over the last {self.window} steps): its motion "
                    "code has collapsed to a constant, so this run learns neither egomotion "
                    "nor intrinsics")
        else:
            since = ("its spread is not measured again yet since the run resumed"
                     if spread is None else
                     f"it has moved since: rotations up to {spread:.1e} rad apart over the "
                     f"last {self.window} steps")
            what = (f"the pose head predicted the same rotation for every pair over the "
                    f"{self.window} steps up to step {self.collapsed_at}: its motion code "
                    f"collapsed to a constant ({since}), and nothing pinned the intrinsics "
                    "or the egomotion while it was constant")
        return (what + " (results/motion_code_collapse/README.md: a learning-rate warm-up, "
                "train.warmup_steps (as in the cpu preset), and a slower encoder, e.g. "
                "train.lr_multipliers={encoder: 0.3, intrinsics: 30.0}, each saved some of "
                "the collapsed runs there; the training seed decides as much).")

    def n_pairs(self) -> int:
        return min(self.steps, self.window) * self.pairs_per_step

    def report(self, intrinsics: Sequence[float]) -> dict[str, dict[str, Any]]:
        """:func:`diagnose` with the current learned ``intrinsics`` (pixels)."""
        n = self.n_pairs()
        rms = (math.sqrt(self.values["rotation_x_ms"]), math.sqrt(self.values["rotation_y_ms"]))
        informative = (round(self.values["rotation_x_informative"] * n),
                       round(self.values["rotation_y_informative"] * n))
        return diagnose(intrinsics, self.width, self.height, rms, n, informative)

    def record(self, intrinsics: Sequence[float]) -> dict[str, Any]:
        """Flat fields for ``metrics.jsonl`` (an infinite bound is logged as None)."""
        rep = self.report(intrinsics)
        finite = lambda v: v if v is not None and math.isfinite(v) else None
        rec: dict[str, Any] = {f"{k}_recent": v for k, v in self.values.items()}
        for name in ("fx", "fy"):
            rec[f"bound_{name}_px"] = finite(rep[name]["bound_px"])
            rec[f"bound_{name}_rel"] = finite(rep[name]["relative_bound"])
            rec[f"verdict_{name}"] = rep[name]["verdict"]
        rec["rotation_spread_max"] = self.max_spread_rad()
        rec["motion_collapsed"] = self.motion_collapsed()
        rec["motion_collapsed_at"] = self.collapsed_at
        return rec

    def restore(self, record: dict[str, Any], step: int) -> None:
        """Continue from the last ``metrics.jsonl`` record of a resumed run."""
        for name in self.FIELDS:
            if f"{name}_recent" in record:
                self.values[name] = float(record[f"{name}_recent"])
        self.steps = int(step)
        self.spreads.clear()
        at = record.get("motion_collapsed_at")
        self.collapsed_at = None if at is None else int(at)


def jsonable(value: Any) -> Any:
    """``value`` with non-finite floats as None (strict JSON has no Infinity)."""
    if isinstance(value, dict):
        return {k: jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [jsonable(v) for v in value]
    if isinstance(value, (float, np.floating)):
        return float(value) if math.isfinite(value) else None
    if isinstance(value, np.integer):
        return int(value)
    return value


def report_warnings(report: dict[str, Any]) -> list[str]:
    """The warnings of an ``observability.json`` report: intrinsics that are no camera's,
    metric scale on an undetermined fx, and a pose head that answered every pair alike."""
    return [report[key] for key in ("intrinsics_warning", "warning", "motion_warning")
            if report.get(key)]


def summary_lines(report: dict[str, Any]) -> list[str]:
    """Human-readable lines for an ``observability.json`` report (train/infer CLIs)."""
    params = report.get("parameters", {})
    lines = [f"intrinsics ({report.get('intrinsics_mode', 'learned')}): "
             + ", ".join(f"{name} {p['verdict']}" + (
                 f" (bound {p['relative_bound']:.0%})" if p.get("relative_bound") is not None
                 and math.isfinite(p["relative_bound"]) and name in ("fx", "fy") else "")
                 for name, p in params.items())]
    return lines + ["WARNING: " + w for w in report_warnings(report)]


def unknown_observability(mode: str = "learned") -> dict[str, Any]:
    """The report of an export whose run has no ``observability.json`` (an older run)."""
    if mode == "calibrated":
        return {"intrinsics_mode": mode, "parameters": {}, "warning": None}
    return {"intrinsics_mode": mode, "parameters": {},
            "warning": "the training run has no observability.json (it predates the "
                       "self-diagnosis): whether its footage determined fx is unknown"}

"""The rig's motion along one drive and the road it follows."""
from __future__ import annotations

import datetime as _dt
from dataclasses import dataclass

import numpy as np

from .config import PROFILES, SyntheticConfig
from .layout import _LAYOUT_CELL_M
from .rig import Rig
from .rotations import _rot_x, _rot_y, _rot_z

LANE_OFFSET_M = 1.75        # the vehicle drives in the right lane, 1.75 m right of the centre
MIN_TURN_RADIUS_M = 10.0    # tighter road turns would fold the scene onto itself


@dataclass
class Trajectory:
    """Sampled motion of one drive.

    ``times``: seconds since frame 0 ``[N]``; ``stamps_ns``: absolute nanoseconds since the
    epoch ``[N]``; ``R_wc``: rectified-rig orientation, camera -> world ``[N, 3, 3]``;
    ``c0``: camera-0 centre in the world ``[N, 3]`` (metres, world y down, ground y = 0);
    ``road``: road centreline ``[M, 2]`` (world x, z) at 0.5 m arc spacing, extending 15 m
    before the first and 120 m beyond the last frame; ``yaw_rate_path``: the path's peak yaw
    rate actually used (rad/frame; lower than requested if the turn radius limit bit).
    """
    times: np.ndarray
    stamps_ns: np.ndarray
    R_wc: np.ndarray
    c0: np.ndarray
    road: np.ndarray
    yaw_rate_path: float

    def camera_poses(self, rig: Rig, cam: int) -> np.ndarray:
        """Camera ``cam`` -> world ``[N, 4, 4]``."""
        n = len(self.times)
        t = np.tile(np.eye(4), (n, 1, 1))
        t[:, :3, :3] = self.R_wc
        t[:, :3, 3] = self.c0 + self.R_wc @ rig.centres[cam]
        return t

    def relative_poses(self, rig: Rig, cam: int) -> np.ndarray:
        """Camera ``cam`` poses in its first frame (KITTI pose files) ``[N, 4, 4]``."""
        t = self.camera_poses(rig, cam)
        r0, p0 = t[0, :3, :3], t[0, :3, 3]
        out = t.copy()
        out[:, :3, :3] = np.einsum("ji,njk->nik", r0, t[:, :3, :3])
        out[:, :3, 3] = (t[:, :3, 3] - p0) @ r0
        out[0] = np.eye(4)                    # exactly, not up to rounding
        return out


def _turn_schedule(rng, duration: float, peak: float) -> list[tuple[float, float, float]]:
    """(start s, length s, peak rad/s) of the turns of a drive: short straight first, then the
    first turn at the full peak (so every drive long enough reaches the requested rate), then
    alternating straights and turns of random sign and 50-100 % of the peak."""
    turns, t, first = [], rng.uniform(0.3, 1.5), True
    while t < duration:
        length = rng.uniform(2.5, 5.0)
        amp = peak if first else peak * rng.uniform(0.5, 1.0)
        turns.append((t, length, amp * (1.0 if rng.random() < 0.5 else -1.0)))
        t += length + rng.uniform(1.5, 5.0)
        first = False
    return turns


def _sines(rng, t: np.ndarray, amp: float, freqs: tuple[tuple[float, float], ...],
           weights: tuple[float, ...]) -> np.ndarray:
    out = np.zeros_like(t)
    for (lo, hi), wgt in zip(freqs, weights):
        out += wgt * np.sin(2 * np.pi * rng.uniform(lo, hi) * t + rng.uniform(0, 2 * np.pi))
    return amp * out


def simulate_trajectory(cfg: SyntheticConfig, n_frames: int, rng: np.random.Generator) -> Trajectory:
    """Smooth motion of the rig for one drive (``cfg`` resolved).

    ``drive``: the vehicle follows its path in the right lane; turns have a sin^2 yaw-rate
    profile peaking at ``cfg.yaw_rate`` rad/frame, the speed drops by up to
    ``cfg.turn_slowdown`` (40 %) in turns (and varies by up to ``cfg.speed_variation`` of
    itself everywhere), and pitch/roll/height oscillate a little (sums of two sines,
    0.3-2.5 Hz). ``handheld``: a walking camera; the path turns gently (radius >= 10 m) and a
    panning oscillation supplies the yaw rate, with strong pitch/roll at walking frequencies.
    """
    fps, v0 = float(cfg.fps), float(cfg.speed)
    handheld = cfg.profile == "handheld"
    duration = (n_frames - 1) / fps
    dt = 1.0 / (fps * 8.0)
    t_pre, t_post = 15.0 / v0, 120.0 / v0
    t = np.arange(-t_pre, duration + t_post + dt, dt)

    # Path yaw rate (rad/s), limited so that the turn radius stays >= MIN_TURN_RADIUS_M.
    want = cfg.yaw_rate * fps
    slow = cfg.turn_slowdown if not handheld else 0.0
    v_turn = v0 * (1.0 - slow)
    peak = min(want if not handheld else 0.5 * want, v_turn / MIN_TURN_RADIUS_M)
    omega = np.zeros_like(t)
    for start, length, amp in _turn_schedule(rng, duration, peak):
        m = (t >= start) & (t < start + length)
        omega[m] += amp * np.sin(np.pi * (t[m] - start) / length) ** 2
    speed = v0 * (1.0 - slow * np.abs(omega) / max(peak, 1e-12)) \
        * (1.0 + 0.03 * np.sin(2 * np.pi * t / rng.uniform(6, 12) + rng.uniform(0, 6.3)))
    if cfg.speed_variation > 0:
        # Speed that changes on its own (periods of 6-20 s), not only in turns: with a steady
        # speed, a pose network's best guess for a straight step is the mean speed, whatever
        # the images show (results/trajectory_errors).
        speed = speed * (1.0 + _sines(rng, t, cfg.speed_variation, ((0.05, 0.1), (0.1, 0.17)),
                                      (0.6, 0.4)))
    if peak > 0:
        omega = np.clip(omega, -speed / MIN_TURN_RADIUS_M, speed / MIN_TURN_RADIUS_M)

    # Integrate heading and position (trapezoid), then put frame 0 at the origin, heading +z.
    def integrate(y):
        out = np.concatenate([[0.0], np.cumsum(0.5 * (y[1:] + y[:-1]) * dt)])
        return out - np.interp(0.0, t, out)

    psi = integrate(omega)
    x, z = integrate(speed * np.sin(psi)), integrate(speed * np.cos(psi))

    if handheld:
        # Panning: one dominant sine whose peak rate is the requested yaw rate (a period of
        # 3-5 s, so any clip of a few seconds reaches it), plus a small faster wobble.
        f1, f2 = rng.uniform(0.2, 0.33), rng.uniform(0.6, 0.9)
        a_pan = min(want / (2 * np.pi * f1), 0.5)
        ph1, ph2 = rng.uniform(0, 6.3, 2)
        pan = a_pan * (np.sin(2 * np.pi * f1 * t + ph1) + 0.05 * np.sin(2 * np.pi * f2 * t + ph2))
        pitch = _sines(rng, t, cfg.pitch_amp, ((0.4, 0.9), (1.6, 2.4)), (0.65, 0.35))
        roll = _sines(rng, t, cfg.roll_amp, ((0.3, 0.8), (0.9, 1.4)), (0.65, 0.35))
        height = PROFILES["handheld"]["height"] + _sines(rng, t, 0.03, ((1.7, 2.1),), (1.0,))
        lateral = _sines(rng, t, 0.06, ((0.8, 1.0), (0.1, 0.2)), (0.6, 0.4))
    else:
        pan = np.zeros_like(t)
        pitch = _sines(rng, t, cfg.pitch_amp, ((0.3, 0.8), (1.2, 2.5)), (0.65, 0.35))
        roll = _sines(rng, t, cfg.roll_amp, ((0.2, 0.6), (1.0, 2.0)), (0.65, 0.35))
        height = PROFILES["drive"]["height"] + _sines(rng, t, 0.01, ((1.0, 2.0),), (1.0,))
        lateral = _sines(rng, t, 0.08, ((0.05, 0.15),), (1.0,))

    # Frame times: nominal 1/fps with sub-millisecond jitter (KITTI's are not exactly even).
    jitter = np.clip(rng.normal(0.0, 2e-4, n_frames), -6e-4, 6e-4)
    jitter[0] = 0.0
    times = np.arange(n_frames) / fps + jitter
    at = lambda y: np.interp(times, t, y)  # noqa: E731
    psi_f, x_f, z_f = at(psi), at(x), at(z)
    right = np.stack([np.cos(psi_f), -np.sin(psi_f)], 1)
    lat_f = at(lateral)
    c0 = np.stack([x_f + lat_f * right[:, 0], -at(height), z_f + lat_f * right[:, 1]], 1)
    r_wc = np.stack([_rot_y(a) @ _rot_x(p) @ _rot_z(r)
                     for a, p, r in zip(psi_f + at(pan), at(pitch), at(roll))])

    # Road centreline: the path shifted left by the lane offset, resampled every 0.5 m.
    road = np.stack([x - LANE_OFFSET_M * np.cos(psi), z + LANE_OFFSET_M * np.sin(psi)], 1)
    seg = np.hypot(*np.diff(road, axis=0).T)
    arc = np.concatenate([[0.0], np.cumsum(seg)])
    s_new = np.arange(0.0, arc[-1], _LAYOUT_CELL_M)
    road = np.stack([np.interp(s_new, arc, road[:, 0]), np.interp(s_new, arc, road[:, 1])], 1)

    y0, mo, d = (int(v) for v in cfg.date.split("_"))
    day = _dt.datetime(y0, mo, d, tzinfo=_dt.timezone.utc)
    start_ns = int(day.timestamp()) * 10 ** 9 + int(rng.integers(9 * 3600, 17 * 3600)) * 10 ** 9 \
        + int(rng.integers(0, 10 ** 9))
    stamps = start_ns + np.round(times * 1e9).astype(np.int64)
    return Trajectory(times=times, stamps_ns=stamps, R_wc=r_wc, c0=c0, road=road,
                      yaw_rate_path=float(peak / fps))


def _stamp_text(ns: np.ndarray) -> str:
    """KITTI raw timestamps: ``2011-09-26 13:02:25.961661696`` one a line."""
    out = []
    for v in np.asarray(ns, np.int64):
        sec, frac = divmod(int(v), 10 ** 9)
        t = _dt.datetime.fromtimestamp(sec, tz=_dt.timezone.utc)
        out.append(t.strftime("%Y-%m-%d %H:%M:%S") + f".{frac:09d}")
    return "\n".join(out) + "\n"

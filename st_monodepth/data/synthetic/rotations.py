"""Rotation matrices and axis-angle vectors (numpy, float64)."""
from __future__ import annotations

import math

import numpy as np


def _rot_x(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[1, 0, 0], [0, c, -s], [0, s, c]], np.float64)


def _rot_y(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]], np.float64)


def _rot_z(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]], np.float64)


def _rodrigues(v) -> np.ndarray:
    v = np.asarray(v, np.float64)
    th = float(np.linalg.norm(v))
    if th < 1e-15:
        return np.eye(3)
    k = v / th
    kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + math.sin(th) * kx + (1 - math.cos(th)) * kx @ kx


def _small_rotation(rng: np.random.Generator, deg: float) -> np.ndarray:
    """A rotation by exactly ``deg`` degrees about a random axis."""
    axis = rng.normal(size=3)
    return _rodrigues(axis / np.linalg.norm(axis) * math.radians(deg))


def _log_rotation(r: np.ndarray) -> np.ndarray:
    """Axis-angle vector (radians) of rotation matrices ``[..., 3, 3]``."""
    r = np.asarray(r, np.float64)
    cos = np.clip((np.trace(r, axis1=-2, axis2=-1) - 1) / 2, -1, 1)
    th = np.arccos(cos)
    w = np.stack([r[..., 2, 1] - r[..., 1, 2], r[..., 0, 2] - r[..., 2, 0], r[..., 1, 0] - r[..., 0, 1]], -1)
    s = np.sin(th)
    scale = np.where(s > 1e-9, th / np.maximum(2 * s, 1e-300), 0.5)
    return w * scale[..., None]


def relative_rotation_rates(poses: np.ndarray) -> np.ndarray:
    """Per-frame rotation ``[N-1, 3]`` (rx, ry, rz) in radians between consecutive camera
    poses (camera-to-world ``[N, 4, 4]``), expressed in the earlier camera's frame: with
    x right, y down, z forward, ``rx`` is pitch, ``ry`` yaw and ``rz`` roll (eq. 9's r_x, r_y)."""
    r = np.asarray(poses, np.float64)[:, :3, :3]
    rel = np.einsum("nji,njk->nik", r[:-1], r[1:])
    return _log_rotation(rel)

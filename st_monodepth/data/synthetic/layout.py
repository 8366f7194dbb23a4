"""Road coordinates (s arc length, d signed lateral offset) on a grid around the centreline."""
from __future__ import annotations

import cv2
import numpy as np

_LAYOUT_CELL_M = 0.5       # grid cell, and the spacing of the road centreline's samples
_LAYOUT_RADIUS_M = 45.0    # cells farther from the centreline get d = _FAR (off the road strip)
_FAR = 1.0e4


def _layout_map(road: np.ndarray, cell: float, radius: float):
    """Road coordinates (s arc length, d signed lateral offset, metres) of every cell of a grid
    around the centreline (nearest centreline sample, refined along its tangent); cells
    farther than ``radius`` get d = _FAR."""
    tang = np.gradient(road, axis=0)
    tang /= np.linalg.norm(tang, axis=1, keepdims=True)
    right = np.stack([tang[:, 1], -tang[:, 0]], 1)
    arc = np.arange(len(road)) * cell
    lo = road.min(0) - radius - 2 * cell
    hi = road.max(0) + radius + 2 * cell
    nx, nz = int((hi[0] - lo[0]) / cell) + 1, int((hi[1] - lo[1]) / cell) + 1
    out = np.empty((nz, nx, 2), np.float32)
    out[..., 0] = 0.0
    out[..., 1] = _FAR
    blk = 32
    road32 = road.astype(np.float32)
    for bz in range(0, nz, blk):
        for bx in range(0, nx, blk):
            cz = lo[1] + (bz + blk / 2) * cell
            cxx = lo[0] + (bx + blk / 2) * cell
            reach = radius + blk * cell * 0.75
            near = np.flatnonzero(np.abs(road[:, 0] - cxx) + np.abs(road[:, 1] - cz) < reach * 1.42)
            if len(near) == 0:
                continue
            gz = lo[1] + (np.arange(bz, min(bz + blk, nz)) + 0.5) * cell
            gx = lo[0] + (np.arange(bx, min(bx + blk, nx)) + 0.5) * cell
            px, pz = np.meshgrid(gx.astype(np.float32), gz.astype(np.float32))
            pts = np.stack([px.ravel(), pz.ravel()], 1)
            cand = road32[near]
            # |p - c|^2 up to the per-point constant |p|^2, as one matrix product.
            d2 = (cand * cand).sum(1)[None, :] - 2.0 * (pts @ cand.T)
            k = near[np.argmin(d2, axis=1)]
            rel = pts - road[k]
            s = arc[k] + (rel * tang[k]).sum(1)
            d = (rel * right[k]).sum(1)
            far = np.hypot(rel[:, 0], rel[:, 1]) > radius
            d[far] = _FAR
            out[bz:bz + len(gz), bx:bx + len(gx), 0] = s.reshape(px.shape)
            out[bz:bz + len(gz), bx:bx + len(gx), 1] = d.reshape(px.shape)
    return out, (float(lo[0]), float(lo[1]))


def _lookup_layout(layout: np.ndarray, origin, x: np.ndarray, z: np.ndarray) -> np.ndarray:
    """Bilinear (s, d) at world (x, z) ``[N, 2]``; outside the grid d = _FAR."""
    mx = ((x - origin[0]) / _LAYOUT_CELL_M - 0.5).astype(np.float32)
    mz = ((z - origin[1]) / _LAYOUT_CELL_M - 0.5).astype(np.float32)
    n = len(mx)
    if n == 0:
        return np.zeros((0, 2), np.float32)
    cols = min(n, 1024)
    pad = (-n) % cols
    mx = np.concatenate([mx, np.full(pad, -10, np.float32)]).reshape(-1, cols)
    mz = np.concatenate([mz, np.full(pad, -10, np.float32)]).reshape(-1, cols)
    out = cv2.remap(layout, mx, mz, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT,
                    borderValue=(0.0, _FAR, 0, 0))
    return out.reshape(-1, 2)[:n]

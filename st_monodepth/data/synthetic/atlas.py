"""All textures of a drive in one mip-mapped image, looked up trilinearly."""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable

import cv2
import numpy as np

_MIP_LEVELS = 5             # atlas mip levels above level 0
_GUTTER = 2 ** _MIP_LEVELS  # texels around every atlas region (and region alignment)
_ATLAS_WIDTH = 4096


@dataclass
class _Region:
    nx: int                     # texels of content (without gutter)
    ny: int
    m: float                    # metres per texel
    bake: Callable              # bake(x_m [1, W], y_m [H, 1], m) -> [H, W, 3 or 4] float
    ax: int = 0                 # atlas position (top-left of the gutter)
    ay: int = 0

    @property
    def w(self) -> int:
        return -(-(self.nx + 2 * _GUTTER) // _GUTTER) * _GUTTER

    @property
    def h(self) -> int:
        return -(-(self.ny + 2 * _GUTTER) // _GUTTER) * _GUTTER

    @property
    def u0(self) -> float:
        """Level-0 atlas x of the content's left edge (texel i's centre is at i + 0.5)."""
        return float(self.ax + _GUTTER)

    @property
    def v0(self) -> float:
        return float(self.ay + _GUTTER)


class _Atlas:
    """All textures of a drive in one uint8 RGBA image plus its mip levels, packed side by side
    (level 0 left, levels 1.. stacked on the right) so that one ``cv2.remap`` per trilinear
    tap serves every sample of a view. Regions are aligned to and padded by 2^levels texels
    baked from the texture's own extension, so no level bleeds across regions."""

    def __init__(self):
        self.regions: list[_Region] = []

    def add(self, width_m: float, height_m: float, m: float, bake: Callable) -> _Region:
        # (the epsilon keeps exact multiples of the texel from gaining a texel to rounding)
        r = _Region(max(1, int(math.ceil(width_m / m - 1e-6))), max(1, int(math.ceil(height_m / m - 1e-6))), m, bake)
        self.regions.append(r)
        return r

    def texels(self) -> int:
        return sum(r.w * r.h for r in self.regions)

    def build(self) -> None:
        # Shelf packing, tallest first (order of baking stays the order of creation, which
        # keeps the random streams, hence the bytes, independent of the packing).
        order = sorted(range(len(self.regions)), key=lambda i: (-self.regions[i].h, i))
        x = y = shelf = 0
        for i in order:
            r = self.regions[i]
            if r.w > _ATLAS_WIDTH:
                raise ValueError("atlas region wider than the atlas")
            if x + r.w > _ATLAS_WIDTH:
                x, y, shelf = 0, y + shelf, 0
            r.ax, r.ay = x, y
            x += r.w
            shelf = max(shelf, r.h)
        h0 = y + shelf
        h0 = -(-h0 // _GUTTER) * _GUTTER
        w0 = _ATLAS_WIDTH
        lvl0 = np.zeros((h0, w0, 4), np.uint8)
        for r in self.regions:
            xs = ((np.arange(r.w) - _GUTTER + 0.5) * r.m).astype(np.float32)[None, :]
            ys = ((np.arange(r.h) - _GUTTER + 0.5) * r.m).astype(np.float32)[:, None]
            tex = np.ascontiguousarray(r.bake(xs, ys, r.m), np.float32)
            dst = lvl0[r.ay:r.ay + r.h, r.ax:r.ax + r.w]
            # One saturating, rounding pass to uint8 (textures are >= 0; alpha 255 if absent).
            dst[..., :tex.shape[-1]] = cv2.convertScaleAbs(tex, alpha=255.0).reshape(tex.shape)
            if tex.shape[-1] == 3:
                dst[..., 3] = 255
            r.bake = None                   # frees what the closure holds (e.g. the whole road strip)
        packed = np.zeros((h0, w0 + w0 // 2, 4), np.uint8)
        packed[:, :w0] = lvl0
        cur, yy = lvl0, 0
        for _ in range(_MIP_LEVELS):
            cur = cv2.resize(cur, (cur.shape[1] // 2, cur.shape[0] // 2), interpolation=cv2.INTER_AREA)
            packed[yy:yy + cur.shape[0], w0:w0 + cur.shape[1]] = cur
            yy += cur.shape[0]
        self.packed = packed

    def sample(self, u: np.ndarray, v: np.ndarray, lam: np.ndarray) -> np.ndarray:
        """Trilinear lookup ``[N, 4]`` uint8 (0-255) at level-0 texel coordinates ``u``,
        ``v`` (texel i's centre at i + 0.5) and mip level ``lam`` (log2 of the footprint in
        level-0 texels). Level l >= 1 sits at x = W0, y = H0 (1 - 2^(1-l)) of the packed
        image, so its coordinates are analytic (no table gathers)."""
        n = len(u)
        if n == 0:
            return np.zeros((0, 4), np.uint8)
        cols = min(n, 1024)
        rows = -(-n // cols)
        f32 = np.float32
        lam = np.clip(lam, f32(0.0), f32(_MIP_LEVELS))
        l0 = np.minimum(lam.astype(np.int32), _MIP_LEVELS - 1)
        h0, w0 = f32(self.packed.shape[0]), f32(self.packed.shape[1] * 2 // 3)
        sc = np.ldexp(f32(1.0), -l0).astype(f32)                  # 2^-l0
        pos = (l0 > 0).astype(f32)
        maps = np.zeros((5, rows * cols), f32)                     # x0, y0, x1, y1, frac
        np.multiply(u, sc, out=maps[0, :n])
        maps[0, :n] += pos * w0 - f32(0.5)
        np.multiply(v, sc, out=maps[1, :n])
        maps[1, :n] += pos * h0 * (1 - 2 * sc) - f32(0.5)
        np.multiply(u, f32(0.5) * sc, out=maps[2, :n])
        maps[2, :n] += w0 - f32(0.5)
        np.multiply(v, f32(0.5) * sc, out=maps[3, :n])
        maps[3, :n] += h0 * (1 - sc) - f32(0.5)
        np.subtract(lam, l0, out=maps[4, :n])
        maps = maps.reshape(5, rows, cols)
        t0 = cv2.remap(self.packed, maps[0], maps[1], cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
        t1 = cv2.remap(self.packed, maps[2], maps[3], cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
        mixed = cv2.blendLinear(t0, t1, np.ascontiguousarray(1.0 - maps[4]), np.ascontiguousarray(maps[4]))
        return mixed.reshape(-1, 4)[:n]

"""Ray grids (pinhole cameras, the Velodyne) and the exact ray-face caster."""
from __future__ import annotations

import math

import numpy as np

from .scene import Scene

# Velodyne HDL-64E: upper block +2..-8.33 deg, lower block -8.87..-24.87 deg.
LIDAR_ELEVATIONS_DEG = np.concatenate([np.linspace(2.0, -8.33, 32), np.linspace(-8.87, -24.87, 32)])
LIDAR_MIN_RANGE_M = 0.9
LIDAR_MAX_RANGE_M = 120.0


class _PinholeGrid:
    """Sample rays of a pinhole camera, ``r = ((u - cx)/fx, (v - cy)/fy, 1)`` (so the ray
    parameter of a hit is its z depth), on a grid ``ss`` times denser than the pixels that
    contains every pixel centre."""

    def __init__(self, K: np.ndarray, width: int, height: int, ss: int):
        self.ss, self.W, self.H = ss, width, height
        fx, fy, cx, cy = K[0, 0], K[1, 1], K[0, 2], K[1, 2]
        if ss == 2:
            u = (np.arange(2 * width + 1) - 1) / 2.0
            v = (np.arange(2 * height + 1) - 1) / 2.0
        else:
            u = (np.arange(width * ss) + 0.5) / ss - 0.5
            v = (np.arange(height * ss) + 0.5) / ss - 0.5
        self.u, self.v = u, v
        self.X = ((u - cx) / fx).astype(np.float32)
        self.Y = ((v - cy) / fy).astype(np.float32)
        self.shape = (len(v), len(u))
        self.fx, self.fy, self.cx, self.cy = fx, fy, cx, cy
        self.Xf = np.broadcast_to(self.X[None, :], self.shape).ravel()
        self.Yf = np.broadcast_to(self.Y[:, None], self.shape).ravel()
        self.lr15 = (0.75 * np.log2(1.0 + self.Xf ** 2 + self.Yf ** 2)).astype(np.float32)
        self.f_ss = float(max(fx, fy) * ss)
        # Flat sample index of every pixel centre, in pixel order.
        k = 1 if ss > 1 else 0
        rr, cc = np.mgrid[0:height, 0:width]
        self.centre_idx = ((k + ss * rr) * self.shape[1] + (k + ss * cc)).ravel()

    def linear(self, c, r0, r1, c0, c1) -> np.ndarray:
        """``c . r`` over the sample block ``[r0:r1, c0:c1]``; ``c`` is ``[3]`` or ``[k, 3]``
        (then ``[k, h, w]``): separable, one broadcast add per element."""
        c = np.asarray(c, np.float32)
        if c.ndim == 1:
            return (c[1] * self.Y[r0:r1] + c[2])[:, None] + (c[0] * self.X[c0:c1])[None, :]
        return (c[:, 1, None] * self.Y[None, r0:r1] + c[:, 2, None])[:, :, None] \
            + (c[:, 0, None] * self.X[None, c0:c1])[:, None, :]

    def rays(self, r: np.ndarray, c: np.ndarray):
        """Ray components at sample (row, col) index arrays."""
        return np.take(self.X, c), np.take(self.Y, r), None

    def index_range(self, lo, hi, axis: int):
        """Sample indices whose pixel coordinate lies in [lo, hi] (with one sample margin)."""
        coords = self.u if axis == 0 else self.v
        step = coords[1] - coords[0]
        i0 = np.floor((lo - coords[0]) / step).astype(np.int64)
        i1 = np.ceil((hi - coords[0]) / step).astype(np.int64) + 2
        n = len(coords)
        return np.clip(i0, 0, n), np.clip(i1, 0, n)

    def filter(self, img: np.ndarray) -> np.ndarray:
        """Samples ``[Hs, Ws, C]`` -> pixels ``[H, W, C]``: [1,2,1]/4 tent for ss = 2, box else."""
        if self.ss == 1:
            return img
        if self.ss == 2:
            img = 0.25 * img[0:-1:2] + 0.5 * img[1::2] + 0.25 * img[2::2]
            return 0.25 * img[:, 0:-1:2] + 0.5 * img[:, 1::2] + 0.25 * img[:, 2::2]
        h, w = self.H, self.W
        return img.reshape(h, self.ss, w, self.ss, -1).mean(axis=(1, 3))

    def centres(self, a: np.ndarray) -> np.ndarray:
        """The samples at pixel centres ``[H, W]``."""
        if self.ss == 2:
            return a[1::2, 1::2]
        k = (self.ss - 1) // 2
        return a[k::self.ss, k::self.ss]


class _SphericalGrid:
    """Velodyne rays: rows = beams (descending elevation), columns = azimuth (Velodyne frame:
    x forward, y left, z up); unit directions, so the ray parameter is the range."""

    def __init__(self, hfov_deg: float, res_deg: float):
        el = np.radians(LIDAR_ELEVATIONS_DEG)
        n_az = max(1, int(round(hfov_deg / res_deg)))
        az = np.radians((np.arange(n_az) + 0.5) * res_deg - hfov_deg / 2)
        self.el, self.az = el, az
        ce = np.cos(el)[:, None]
        self.RX = (ce * np.cos(az)[None]).astype(np.float32)
        self.RY = (ce * np.sin(az)[None]).astype(np.float32)
        self.RZ = np.broadcast_to(np.sin(el)[:, None], self.RX.shape).astype(np.float32)
        self.shape = self.RX.shape
        self.R = np.stack([self.RX, self.RY, self.RZ])
        self.res = math.radians(res_deg)
        self.full = hfov_deg >= 359.999

    def linear(self, c, r0, r1, c0, c1) -> np.ndarray:
        c = np.asarray(c, np.float32)
        blk = self.R[:, r0:r1, c0:c1]
        if c.ndim == 1:
            return c[0] * blk[0] + c[1] * blk[1] + c[2] * blk[2]
        return np.tensordot(c, blk, axes=1)

    def rays(self, r: np.ndarray, c: np.ndarray):
        i = r * self.shape[1] + c
        return np.take(self.RX, i), np.take(self.RY, i), np.take(self.RZ, i)


def _view_faces(scene: Scene, R_vw: np.ndarray, o: np.ndarray, max_range: float):
    """Faces in view coordinates (front-facing, within range): dict of arrays."""
    # Range first, on precomputed centres (cheap), so long drives cost what their
    # neighbourhood costs.
    dx, dz = scene.centre_xz[:, 0] - o[0], scene.centre_xz[:, 1] - o[2]
    near = np.flatnonzero(dx * dx + dz * dz < (max_range + scene.radius) ** 2)
    rel = scene.p0[near] - o
    P0 = rel @ R_vw.T
    N = scene.n[near] @ R_vw.T
    h = np.einsum("ij,ij->i", N, P0)
    front = np.flatnonzero(h < -1e-6)
    keep = near[front]
    P0, N, h = P0[front], N[front], h[front]
    A = scene.a[keep] @ R_vw.T
    B = scene.b[keep] @ R_vw.T
    la, lb = scene.la[keep], scene.lb[keep]
    corners = np.stack([P0, P0 + la[:, None] * A, P0 + la[:, None] * A + lb[:, None] * B,
                        P0 + lb[:, None] * B], 1)
    return dict(idx=keep, P0=P0, A=A, B=B, N=N, h=h, la=la, lb=lb, corners=corners,
                sa0=np.einsum("ij,ij->i", A, P0), sb0=np.einsum("ij,ij->i", B, P0))


def _clip_near(poly: np.ndarray, near: float) -> np.ndarray:
    """Clip a convex polygon ``[k, 3]`` to z >= near (Sutherland-Hodgman, one plane)."""
    out = []
    k = len(poly)
    for i in range(k):
        p, q = poly[i], poly[(i + 1) % k]
        pin, qin = p[2] >= near, q[2] >= near
        if pin:
            out.append(p)
        if pin != qin:
            t = (near - p[2]) / (q[2] - p[2])
            out.append(p + t * (q - p))
    return np.array(out) if out else np.zeros((0, 3))


def _pinhole_bounds(vf: dict, grid: _PinholeGrid, near: float = 0.05):
    """Per-face sample-index bounds (r0, r1, c0, c1) and the max inverse depth; faces entirely
    behind the camera or off screen get empty bounds."""
    c = vf["corners"]
    z = c[..., 2]
    n = len(z)
    umin = np.full(n, np.inf)
    umax = np.full(n, -np.inf)
    vmin, vmax = umin.copy(), umax.copy()
    zmin = np.maximum(z.min(1), near)
    front = z.min(1) >= near
    if front.any():
        cf = c[front]
        u = grid.fx * cf[..., 0] / cf[..., 2] + grid.cx
        v = grid.fy * cf[..., 1] / cf[..., 2] + grid.cy
        umin[front], umax[front] = u.min(1), u.max(1)
        vmin[front], vmax[front] = v.min(1), v.max(1)
    for i in np.flatnonzero(~front & (z.max(1) > near)):
        poly = _clip_near(c[i], near)
        u = grid.fx * poly[:, 0] / poly[:, 2] + grid.cx
        v = grid.fy * poly[:, 1] / poly[:, 2] + grid.cy
        umin[i], umax[i], vmin[i], vmax[i] = u.min(), u.max(), v.min(), v.max()
    ok = np.isfinite(umin)
    c0, c1 = grid.index_range(np.where(ok, umin, 0), np.where(ok, umax, -1), 0)
    r0, r1 = grid.index_range(np.where(ok, vmin, 0), np.where(ok, vmax, -1), 1)
    empty = ~ok | (c1 <= c0) | (r1 <= r0)
    r1 = np.where(empty, r0, r1)
    return np.stack([r0, r1, c0, c1], 1), 1.0 / zmin


def _spherical_bounds(vf: dict, grid: _SphericalGrid, samples: int = 8):
    """Bounds of faces in (beam, azimuth) indices from densely sampled outlines."""
    c = vf["corners"]
    t = (np.arange(samples) / samples)[None, None, :, None]
    nxt = np.roll(c, -1, axis=1)
    pts = (c[:, :, None, :] * (1 - t) + nxt[:, :, None, :] * t).reshape(len(c), -1, 3)
    az = np.arctan2(pts[..., 1], pts[..., 0])
    el = np.arctan2(pts[..., 2], np.hypot(pts[..., 0], pts[..., 1]))
    a_lo, a_hi = az.min(1), az.max(1)
    wrap = (a_hi - a_lo > np.pi) & (pts[..., 0].min(1) < 0)
    margin = 2 * grid.res
    n_az = grid.shape[1]
    a0 = grid.az[0] - 0.5 * grid.res
    c0 = np.floor((a_lo - margin - a0) / grid.res).astype(np.int64)
    c1 = np.ceil((a_hi + margin - a0) / grid.res).astype(np.int64) + 1
    c0 = np.where(wrap, 0, np.clip(c0, 0, n_az))
    c1 = np.where(wrap, n_az, np.clip(c1, 0, n_az))
    el_desc = grid.el
    e_margin = np.radians(0.6)
    # rows are in descending elevation: row i is inside if el_lo - m <= el[i] <= el_hi + m
    r0 = np.searchsorted(-el_desc, -(el.max(1) + e_margin), side="left")
    r1 = np.searchsorted(-el_desc, -(el.min(1) - e_margin), side="right")
    empty = (c1 <= c0) | (r1 <= r0)
    r1 = np.where(empty, r0, r1)
    return np.stack([r0, r1, c0, c1], 1), 1.0 / np.maximum(np.abs(vf["h"]), 1e-3)


def _cast(grid, vf: dict, bounds: np.ndarray, wmax: np.ndarray, ground: tuple | None, want_sq: bool = True):
    """Nearest hit of every ray: returns ``w`` (1 / ray parameter, 0 = no hit), ``ids``
    (-1 sky, 0 ground, k >= 1 view face k - 1), and ``sq`` ``[2, ...]``: the hit's face
    coordinates (m, offset by the face's sa0 / sb0), or None without ``want_sq``.

    Each face: ``w = (n/h) . r`` (linear in the ray), ``s = (a . r) / w``, ``q = (b . r) / w``
    over its conservative bounds; a sample takes the face if it is nearer (larger w) and
    (s, q) lies inside the rectangle. Faces go front to back and are skipped when everything
    in their bounds is already nearer than the face can be."""
    shape = grid.shape
    w = np.zeros(shape, np.float32)
    ids = np.full(shape, -1, np.int16)
    sq = np.zeros((2,) + shape, np.float32) if want_sq else None
    if ground is not None:
        n_g, h_g = ground
        wg = grid.linear(n_g / h_g, 0, shape[0], 0, shape[1])
        w = np.maximum(wg, np.float32(0.0))
        ids = np.where(wg > 0, np.int16(0), np.int16(-1))
    coef = np.stack([vf["N"] / vf["h"][:, None], vf["A"], vf["B"]], 1).astype(np.float32)   # [F, 3, 3]
    lo = np.stack([vf["sa0"], vf["sb0"]], 1).astype(np.float32)
    hi = lo + np.stack([vf["la"], vf["lb"]], 1).astype(np.float32)
    order = np.argsort(-wmax, kind="stable")
    area = (bounds[:, 1] - bounds[:, 0]) * (bounds[:, 3] - bounds[:, 2])
    valid = area > 0
    small = valid & (area <= _SMALL_FACE_SAMPLES)
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        for k in order[(valid & ~small)[order]]:
            r0, r1, c0, c1 = bounds[k]
            wb = w[r0:r1, c0:c1]
            if wb.min() >= wmax[k]:
                continue                        # everything here is already nearer
            lin = grid.linear(coef[k], r0, r1, c0, c1)
            wk = lin[0]
            m = wk > wb
            if not m.any():
                continue
            st = lin[1:] / wk
            inside = (st >= lo[k, :, None, None]) & (st <= hi[k, :, None, None])
            m &= inside[0] & inside[1]
            if not m.any():
                continue
            wb[...] = np.where(m, wk, wb)
            ib = ids[r0:r1, c0:c1]
            ib[...] = np.where(m, np.int16(k + 1), ib)
            if want_sq:
                sb = sq[:, r0:r1, c0:c1]
                sb[...] = np.where(m, st, sb)
        if small.any():
            _cast_small(grid, np.flatnonzero(small), bounds, coef, lo, hi, w, ids, sq)
    return w, ids, sq


_SMALL_FACE_SAMPLES = 512


def _cast_small(grid, faces: np.ndarray, bounds, coef, lo, hi, w, ids, sq) -> None:
    """All small faces at once: one flat array of (face, sample) pairs, tested like the big
    faces, then the nearest candidate per sample wins (order-independent, like the loop).
    Replaces a Python iteration per face (most faces are small: far cars, poles, signs)."""
    b = bounds[faces]
    hh, ww = b[:, 1] - b[:, 0], b[:, 3] - b[:, 2]
    area = hh * ww
    n = int(area.sum())
    f = np.repeat(np.arange(len(faces)), area)
    j = np.arange(n) - np.repeat(np.cumsum(area) - area, area)
    wrep = np.repeat(ww, area)
    r = np.repeat(b[:, 0], area) + j // wrep
    c = np.repeat(b[:, 2], area) + j % wrep
    rx, ry, rz = grid.rays(r, c)
    cf = coef[faces][f]                                   # [n, 3, 3]
    if rz is None:                                        # pinhole: r = (X, Y, 1)
        lin = cf[:, :, 0] * rx[:, None] + cf[:, :, 1] * ry[:, None] + cf[:, :, 2]
    else:
        lin = cf[:, :, 0] * rx[:, None] + cf[:, :, 1] * ry[:, None] + cf[:, :, 2] * rz[:, None]
    flat = r * w.shape[1] + c
    wk = lin[:, 0]
    st = lin[:, 1:] / wk[:, None]
    fl, fh = lo[faces][f], hi[faces][f]
    ok = (wk > np.take(w.ravel(), flat)) & np.all((st >= fl) & (st <= fh), axis=1)
    if not ok.any():
        return
    cand = np.flatnonzero(ok)
    # Nearest per sample: sort by (sample, -w), keep the first of each sample.
    o = cand[np.lexsort((-wk[cand], flat[cand]))]
    first = np.concatenate([[True], flat[o][1:] != flat[o][:-1]])
    win = o[first]
    idx = flat[win]
    w.ravel()[idx] = wk[win]
    ids.ravel()[idx] = (faces[f[win]] + 1).astype(np.int16)
    if sq is not None:
        sq.reshape(2, -1)[:, idx] = st[win].T


def _ground_plane(R_vw: np.ndarray, o: np.ndarray):
    """The ground (world y = 0, normal up) in view coordinates: (n, h) with n . X = h."""
    n = R_vw @ np.array([0.0, -1.0, 0.0])
    h = float(n @ (R_vw @ (np.zeros(3) - o)))
    return n, h

"""Procedural textures, baked into the atlas: value noise, box-filtered patterns, facades,
the road strip, off-road ground and clouds."""
from __future__ import annotations

import math

import cv2
import numpy as np


def _hash01(i: np.ndarray, j: np.ndarray, seed: int) -> np.ndarray:
    """Deterministic uniform [0, 1) per integer lattice node (splitmix64-style mixing), so
    noise depends only on (seed, absolute position) and any two bakes of the same area agree."""
    mask = np.uint64(0xFFFFFFFFFFFFFFFF)
    h = (np.asarray(i, np.int64).view(np.uint64) * np.uint64(0x9E3779B97F4A7C15)) \
        ^ (np.asarray(j, np.int64).view(np.uint64) * np.uint64(0xC2B2AE3D27D4EB4F)) \
        ^ np.uint64((seed * 0x165667B19E3779F9) & 0xFFFFFFFFFFFFFFFF)
    h &= mask
    h ^= h >> np.uint64(33)
    h *= np.uint64(0xFF51AFD7ED558CCD)
    h ^= h >> np.uint64(33)
    h *= np.uint64(0xC4CEB9FE1A85EC53)
    h ^= h >> np.uint64(33)
    return (h >> np.uint64(11)).astype(np.float64) * (1.0 / 2 ** 53)


def _regular_step(x: np.ndarray, axis: int) -> float | None:
    """Spacing of a regular coordinate vector shaped (1, W) (axis 1) or (H, 1) (axis 0)."""
    if x.ndim != 2 or x.shape[1 - axis] != 1 or x.shape[axis] < 2:
        return None
    return float(x.flat[-1] - x.flat[0]) / (x.shape[axis] - 1)


def _noise(seed: int, x: np.ndarray, y: np.ndarray, cell: float, period: tuple[float, float] | None = None
           ) -> np.ndarray:
    """Smooth value noise (about unit variance) at coordinates ``x``, ``y`` (metres) with
    feature size ``cell``. ``period`` (px, py) in metres makes it tile (a multiple of
    ``cell``): hashed lattice values interpolated bicubically at arbitrary coordinates, so
    it depends only on (seed, position). Without a period, on the regular texel grids of a
    bake (x a row, y a column), a random lattice every ``round(cell / texel)`` texels is
    upsampled with one aligned ``cv2.resize`` (much faster; consistent within one bake)."""
    x = np.asarray(x, np.float64)
    y = np.asarray(y, np.float64)
    sx, sy = _regular_step(x, 1), _regular_step(y, 0)
    if period is None and sx is not None and sy is not None and abs(sx - sy) < 1e-3 * sx:
        k = max(1, int(round(cell / sx)))
        h, w = y.shape[0], x.shape[1]
        nh, nw = -(-h // k) + 1, -(-w // k) + 1
        lat = np.random.default_rng(seed & 0xFFFFFFFFFFFF).standard_normal((nh, nw)).astype(np.float32)
        if k == 1:
            return lat[:h, :w]
        up = cv2.resize(lat, (nw * k, nh * k), interpolation=cv2.INTER_CUBIC)
        return up[:h, :w] * np.float32(1.6)
    i0 = int(math.floor(float(x.min()) / cell)) - 2
    j0 = int(math.floor(float(y.min()) / cell)) - 2
    ni = int(math.floor(float(x.max()) / cell)) + 3 - i0 + 1
    nj = int(math.floor(float(y.max()) / cell)) + 3 - j0 + 1
    ii, jj = np.meshgrid(np.arange(i0, i0 + ni), np.arange(j0, j0 + nj))
    if period is not None:
        ii = np.mod(ii, int(round(period[0] / cell)))
        jj = np.mod(jj, int(round(period[1] / cell)))
    grid = ((_hash01(ii, jj, seed) - 0.5) * 3.4641).astype(np.float32)     # unit variance
    mx = (x / cell - i0).astype(np.float32)
    my = (y / cell - j0).astype(np.float32)
    shape = np.broadcast_shapes(mx.shape, my.shape)
    mx, my = np.broadcast_to(mx, shape), np.broadcast_to(my, shape)
    flat = shape if len(shape) == 2 else (1, int(np.prod(shape)))
    out = cv2.remap(grid, np.ascontiguousarray(mx).reshape(flat), np.ascontiguousarray(my).reshape(flat),
                    cv2.INTER_CUBIC, borderMode=cv2.BORDER_REFLECT)
    return (out.reshape(shape) * 1.6).astype(np.float32)   # bicubic lattice noise has std ~0.6


def _fbm(seed: int, x, y, cells: tuple[float, ...], amps: tuple[float, ...], period=None) -> np.ndarray:
    """Multi-octave value noise: sum of ``amps[i] * noise(cells[i])`` (octave i seeded
    ``seed + i``). On bake grids, octaves finer than 1.5 texels are left out: they would
    only be averaged away by the mip levels."""
    x, y = np.asarray(x), np.asarray(y)
    step = _regular_step(x, 1)
    out = np.float32(0.0)
    if period is None and step is not None and _regular_step(y, 0) is not None:
        # Octaves >= 8 texels are summed on a grid 4x coarser and upsampled once (they are
        # smooth at that spacing): one full-resolution pass instead of three per octave.
        coarse = [(i, c, a) for i, (c, a) in enumerate(zip(cells, amps)) if c >= 8 * step]
        if coarse and min(x.shape[1], y.shape[0]) >= 16:
            k = 4
            xc, yc = x[:, ::k], y[::k, :]
            acc = np.float32(0.0)
            for i, c, a in coarse:
                acc = acc + np.float32(a) * _noise(seed * 31 + i, xc, yc, c)
            h, w = y.shape[0], x.shape[1]
            acc = np.broadcast_to(acc, (yc.shape[0], xc.shape[1])).astype(np.float32)
            # Coarse sample j sits at fine index k j: align with an exact affine remap.
            up = cv2.resize(acc, (acc.shape[1] * k, acc.shape[0] * k), interpolation=cv2.INTER_LINEAR)
            shift = (k - 1) / 2.0
            m_ = np.float32([[1, 0, shift], [0, 1, shift]])
            up = cv2.warpAffine(up, m_, (w, h), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
            out = up
        else:
            coarse = []
        done = {i for i, _, _ in coarse}
    else:
        done = set()
    for i, (c, a) in enumerate(zip(cells, amps)):
        if i in done or (period is None and step is not None and c < 1.5 * step):
            continue
        out = out + np.float32(a) * _noise(seed * 31 + i, x, y, c, period)
    return out


def _pulses(x: np.ndarray, period: float, start: float, width: float, m: float) -> np.ndarray:
    """Box-filtered coverage in [0, 1] of intervals ``[start + k period, + width)`` over the
    texel ``[x - m/2, x + m/2]`` (exact integral, so thin lines do not alias when baked)."""
    def cum(v):
        r = v - start
        return np.floor(r / period) * width + np.clip(np.mod(r, period), 0.0, width)
    return (cum(x + 0.5 * m) - cum(x - 0.5 * m)) / m


def _interval(x: np.ndarray, lo: float, hi: float, m: float) -> np.ndarray:
    """Box-filtered coverage of ``[lo, hi]`` over the texel around ``x``."""
    return (np.clip(x + 0.5 * m, lo, hi) - np.clip(x - 0.5 * m, lo, hi)) / m


def _mix(a: np.ndarray, b, t: np.ndarray) -> np.ndarray:
    return a + (np.asarray(b, np.float32) - a) * t[..., None]


def _rgb(base, shape) -> np.ndarray:
    return np.broadcast_to(np.asarray(base, np.float32), tuple(shape) + (3,)).astype(np.float32)


_FACADE_COLOURS = {
    "brick": [(0.55, 0.30, 0.22), (0.62, 0.40, 0.30), (0.50, 0.36, 0.30), (0.70, 0.58, 0.42)],
    "plaster": [(0.80, 0.76, 0.68), (0.72, 0.66, 0.55), (0.62, 0.66, 0.70), (0.78, 0.68, 0.58),
                (0.66, 0.62, 0.60), (0.74, 0.74, 0.64)],
    "panel": [(0.58, 0.58, 0.56), (0.66, 0.64, 0.60), (0.50, 0.54, 0.58)],
}


def _facade_params(rng, height: float) -> dict:
    style = ("brick", "plaster", "panel")[int(rng.choice(3, p=[0.4, 0.4, 0.2]))]
    cols = _FACADE_COLOURS[style]
    base = np.array(cols[int(rng.integers(len(cols)))]) * rng.uniform(0.88, 1.08, 3)
    bw = rng.uniform(0.40, 0.65)
    return dict(
        style=style, base=np.clip(base, 0.1, 0.9), height=height,
        brick=(bw, bw * rng.uniform(0.45, 0.55), rng.uniform(0.025, 0.04)),
        mortar=np.array([0.78, 0.76, 0.72]) * rng.uniform(0.8, 1.05),
        panel=(rng.uniform(1.2, 2.4), rng.uniform(1.0, 1.8)),
        ground_floor=rng.uniform(3.4, 4.4), floor=rng.uniform(2.8, 3.4),
        bay=rng.uniform(2.4, 3.6), win_w=rng.uniform(0.9, 1.5), win_h=rng.uniform(1.2, 1.7),
        sill=rng.uniform(0.8, 1.0), frame=rng.uniform(0.05, 0.09),
        frame_col=np.array([0.85, 0.84, 0.80]) * rng.uniform(0.6, 1.05),
        glass=np.array([0.16, 0.19, 0.24]) * rng.uniform(0.8, 1.4),
        shops=bool(rng.random() < 0.5), windows=bool(rng.random() < 0.9),
        tone_seed=int(rng.integers(2 ** 31)),
    )


def _bake_facade(seed: int, p: dict, x: np.ndarray, y: np.ndarray, m: float, face_len: float,
                 windows: bool) -> np.ndarray:
    """Facade texture at face coordinates ``x`` (along, m, a row) and ``y`` (down from the
    roof line, m, a column); RGB float32. Bricks / panels / plaster with multi-octave
    weathering, plinth and cornice bands, and a window grid. Every edge is box-filtered over
    the texel, so nothing aliases at any texel size; the matchable texture lives mostly at
    0.15-3 m, well above the sampling limit."""
    f32 = np.float32
    x = x.astype(f32)
    y = y.astype(f32)
    zg = f32(p["height"]) - y                                      # height above ground, column
    tones = np.random.default_rng(p["tone_seed"]).normal(0, 1, (67, 61)).astype(f32)
    base = np.asarray(p["base"], f32)
    amp = 1.6 if p["style"] == "plaster" else 1.0
    lum = 1 + _fbm(seed, x, y, (3.0, 1.1, 0.45, 0.18), tuple(a * amp for a in (0.05, 0.05, 0.045, 0.035)))
    joint = None
    if p["style"] == "brick":
        bw, bh, mw = p["brick"]
        row = np.floor(zg / bh)
        xo = x + np.mod(row, 2) * f32(0.5 * bw)                  # running bond
        col = np.floor(xo / bw)
        lum = lum * (1 + f32(0.09) * tones[row.astype(np.int64) % 67, col.astype(np.int64) % 61])
        joint = 1 - (1 - _pulses(zg, bh, 0.0, mw, m)) * (1 - _pulses(xo, bw, 0.0, mw, m))
        joint_col = np.asarray(p["mortar"], f32) * f32(base.mean() / 0.55)
    elif p["style"] == "panel":
        pw, ph = p["panel"]
        ti = np.floor(zg / ph).astype(np.int64) % 67
        tj = np.floor(x / pw).astype(np.int64) % 61
        lum = lum * (1 + f32(0.06) * tones[ti, tj])
        joint = 1 - (1 - _pulses(zg, ph, 0.0, 0.03, m)) * (1 - _pulses(x, pw, 0.0, 0.03, m))
        joint_col = base * f32(0.45)
    # Plinth (darker) and cornice (lighter) bands.
    lum = lum * (1 - f32(0.45) * _interval(zg, -10.0, 0.45, m)) * (1 + f32(0.15) * _interval(y, -10.0, 0.35, m))
    shape = lum.shape
    w_frame = w_glass = None
    if windows and p["windows"]:
        bay = p["bay"]
        n_bays = max(int((face_len - 0.8) // bay), 0)
        x0 = 0.5 * (face_len - n_bays * bay)
        in_bays = _interval(x, x0, x0 + n_bays * bay, m)
        ww, wh, fr = p["win_w"], p["win_h"], p["frame"]
        gf, fl = p["ground_floor"], p["floor"]
        upper = _interval(zg, gf, p["height"] - 0.9, m)
        wz = gf + p["sill"]
        fx_ = _pulses(x, bay, x0 + 0.5 * (bay - ww) - fr, ww + 2 * fr, m) * in_bays
        gx_ = _pulses(x, bay, x0 + 0.5 * (bay - ww), ww, m) * in_bays
        w_frame = fx_ * (_pulses(zg, fl, wz - fr, wh + 2 * fr, m) * upper)
        w_glass = gx_ * (_pulses(zg, fl, wz, wh, m) * upper)
        if p["shops"]:
            sw = 0.8 * bay
            w_frame = w_frame + _pulses(x, bay, x0 + 0.5 * (bay - sw) - fr, sw + 2 * fr, m) * in_bays \
                * _interval(zg, 0.45 - fr, gf - 0.7 + fr, m)
            w_glass = w_glass + _pulses(x, bay, x0 + 0.5 * (bay - sw), sw, m) * in_bays \
                * _interval(zg, 0.45, gf - 0.7, m)
        w_glass = np.clip(w_glass, 0, 1)
        w_frame = np.clip(w_frame, 0, 1) - w_glass                 # the frame ring only
        # Per-window glass tone (a few lit or curtained), brighter towards the top (sky reflection).
        wi = (np.floor((zg - gf) / fl).astype(np.int64) + 7) % 67
        wj = (np.floor((x - x0) / bay).astype(np.int64) * 7 + 3) % 61
        t = tones[wi, wj]
        lit = (t > 1.3).astype(f32)
        glass_l = (1 + f32(0.25) * t) * (1 + f32(0.25) * np.mod(-zg, fl) / f32(fl))
    out = np.empty(shape + (3,), f32)
    glass = np.asarray(p["glass"], f32)
    frame = np.asarray(p["frame_col"], f32)
    warm = np.asarray([0.35, 0.30, 0.18], f32)
    for c in range(3):
        v = lum * base[c]
        if joint is not None:
            v = v + (lum * joint_col[c] - v) * joint
        if w_frame is not None:
            v = v * (1 - w_frame - w_glass) + w_frame * frame[c] + w_glass * (glass_l * glass[c] + lit * warm[c])
        out[..., c] = v
    return out


def _bake_ground_strip(seed: int, s: np.ndarray, d: np.ndarray, m: float) -> np.ndarray:
    """Road texture in road coordinates: ``s`` arc length (row vector), ``d`` signed lateral
    offset (column, positive right), metres. Asphalt lanes with repair patches, dashed centre
    line, edge lines, parking bays, kerb, paving slabs, then a grass/gravel verge.

    Each material is evaluated only on the rows of its band of |d| (plus the texel rows it
    shares with its neighbours, blended by box-filtered coverage)."""
    f32 = np.float32
    s = s.astype(f32)
    d = d.astype(f32)
    out = np.zeros((d.shape[0], s.shape[1], 3), f32)
    ad_all = np.abs(d[:, 0])
    octave = iter(range(10_000))

    def ns(ss, dd, cells, amps):
        return _fbm(seed * 101 + next(octave), ss, dd, cells, amps)

    def asphalt(dd, ad):
        a = 0.34 * (1 + ns(s, dd, (4.0, 1.2, 0.4, 0.13), (0.06, 0.06, 0.06, 0.05)))
        a = a * (1 - 0.35 * np.clip(ns(s, dd, (6.0,), (1.0,)) - 0.9, 0, 0.4))
        wear = np.clip(1 - 0.25 * ns(s, dd, (0.5, 0.15), (1.0, 0.7)), 0.4, 1.0)
        paint = np.clip(_interval(dd, -0.075, 0.075, m) * _pulses(s, 9.0, 0.0, 3.0, m)
                        + _interval(ad, 3.44, 3.56, m)
                        + _interval(ad, 3.6, 5.6, m) * _pulses(s, 6.0, 0.0, 0.12, m), 0, 1) * wear
        return [a * t * (1 - paint) + paint * wv for t, wv in zip((1.0, 1.0, 1.03), (0.86, 0.86, 0.84))]

    def kerb(dd, ad):
        k = 1 + ns(s, dd, (0.8, 0.2), (0.05, 0.05))
        return [k * t for t in (0.62, 0.61, 0.58)]

    def pave(dd, ad):
        tones = np.random.default_rng(seed + next(octave)).normal(0, 1, (61, 997)).astype(f32)
        tile = tones[np.floor(dd / 0.6).astype(np.int64) % 61, np.floor(s / 0.6).astype(np.int64) % 997]
        joints = 1 - (1 - _pulses(s, 0.6, 0.0, 0.02, m)) * (1 - _pulses(ad, 0.6, 0.0, 0.02, m))
        pv = (1 + 0.07 * tile + ns(s, dd, (1.5, 0.3), (0.04, 0.04))) * (1 - 0.48 * joints)
        return [pv * t for t in (0.58, 0.55, 0.50)]

    def verge(dd, ad):
        v = 1 + ns(s, dd, (3.0, 0.9, 0.3, 0.1), (0.12, 0.1, 0.08, 0.06))
        return [v * t for t in (0.36, 0.38, 0.24)]

    bands = [(asphalt, 0.0, 5.7), (kerb, 5.7, 5.95), (pave, 5.95, 9.0), (verge, 9.0, 1e6)]
    for fn, lo, hi in bands:
        for side in ((1,) if lo == 0.0 else (-1, 1)):
            dlo, dhi = (-hi, hi) if lo == 0.0 else ((lo, hi) if side > 0 else (-hi, -lo))
            rows = np.flatnonzero((d[:, 0] + 0.5 * m > dlo) & (d[:, 0] - 0.5 * m < dhi))
            if len(rows) == 0:
                continue
            r0, r1 = rows[0], rows[-1] + 1
            dd, ad = d[r0:r1], np.abs(d[r0:r1])
            wgt = _interval(ad, lo, hi, m) if lo > 0 else _interval(ad, -1.0, hi, m)
            for c, v in enumerate(fn(dd, ad)):
                out[r0:r1, :, c] += v * wgt
    del ad_all
    return out


def _bake_generic_ground(seed: int, x, y, period: float) -> np.ndarray:
    """Tileable grass / dirt for ground away from the road (world x, z in metres)."""
    shape = np.broadcast_shapes(x.shape, y.shape)
    g = _fbm(seed, x, y, (6.4, 1.6, 0.8, 0.4, 0.1), (0.12, 0.1, 0.08, 0.06, 0.05), period=(period, period))
    dirt = np.clip(_fbm(seed + 1, x, y, (12.8, 3.2), (1.0, 0.5), period=(period, period)), -1, 1)
    col = _rgb((0.34, 0.38, 0.22), shape) + (dirt * 0.5 + 0.5)[..., None] * np.float32([0.08, 0.02, 0.0])
    return col * (1 + g)[..., None]


def _bake_clouds(seed: int, x, y, period: float) -> np.ndarray:
    """Tileable cloud layer: RGB cloud colour, alpha cloud density."""
    f = _fbm(seed, x, y, (1024.0, 512.0, 256.0, 128.0), (0.6, 0.3, 0.2, 0.1), period=(period, period))
    a = np.clip((f - 0.05) * 1.6, 0, 0.85)
    shade = 0.9 + 0.08 * _fbm(seed + 1, x, y, (256.0, 128.0), (1.0, 0.5), period=(period, period))
    rgb = np.stack([shade * 0.97, shade * 0.97, shade], -1)
    return np.concatenate([rgb, a[..., None]], -1)


def _bake_simple(seed: int, x, y, base, cells, amps) -> np.ndarray:
    shape = np.broadcast_shapes(x.shape, y.shape)
    return _rgb(base, shape) * (1 + _fbm(seed, x, y, cells, amps))[..., None]

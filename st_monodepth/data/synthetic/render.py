"""Shading the traced samples, and rendering one frame: both cameras, GT depth, the lidar."""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .layout import _lookup_layout
from .raycast import (LIDAR_MAX_RANGE_M, LIDAR_MIN_RANGE_M, _cast, _ground_plane, _PinholeGrid,
                      _pinhole_bounds, _spherical_bounds, _SphericalGrid, _view_faces)
from .rig import Rig
from .scene import _STRIP_HALF_WIDTH_M, Scene
from .trajectory import Trajectory


def _shade(scene: Scene, grid: _PinholeGrid, vf: dict, R_wv: np.ndarray, o: np.ndarray,
           w: np.ndarray, ids: np.ndarray, sq: np.ndarray, h_ground: float) -> np.ndarray:
    """Linear RGB image ``[H, W, 3]`` float32 from the traced sample grid.

    Pixels whose whole filter window (3 x 3 samples) sees one surface are shaded once, at the
    centre sample, with the texture prefiltered for the pixel footprint (mip level + log2 of
    the window in samples): for a planar face that is what averaging its samples gives, at a
    third of the cost. Pixels straddling a depth edge or a surface boundary shade every
    sample of their window and filter them (tent for ss = 2, box for ss = 3)."""
    H, W, ss = grid.H, grid.W, grid.ss
    Ws = grid.shape[1]
    n_c = H * W
    if ss == 1:
        sel, extra = grid.centre_idx, 0.0
    else:
        # Every pixel's centre sample is shaded at the pixel footprint (in pixel order, so
        # the result is the image without a scatter); edge pixels are then replaced by the
        # filtered samples of their window.
        st = ss                                   # window stride in samples (2 or 3)
        c_ids = ids[1::st, 1::st][:H, :W]
        edge = np.zeros((H, W), bool)
        for dy in range(3):
            for dx in range(3):
                if dy != 1 or dx != 1:
                    edge |= ids[dy:dy + st * H:st, dx:dx + st * W:st] != c_ids
        need = np.zeros(grid.shape, bool)
        for dy in range(3):
            for dx in range(3):
                need[dy:dy + st * H:st, dx:dx + st * W:st] |= edge
        edge_idx = np.flatnonzero(need)
        sel = np.concatenate([grid.centre_idx, edge_idx])
        extra = math.log2(ss)
    wf, idf = np.take(w.ravel(), sel), np.take(ids.ravel(), sel)
    sq0, sq1 = np.take(sq[0].ravel(), sel), np.take(sq[1].ravel(), sel)
    col = np.empty((len(sel), 3), np.float32)
    lam_extra = np.zeros(len(sel), np.float32)
    lam_extra[:n_c] = extra
    atlas = scene.atlas
    fm, gm, km = idf > 0, idf == 0, idf < 0
    with np.errstate(divide="ignore", invalid="ignore"):
        lw = 1.5 * np.log2(wf)

    # Faces: atlas coordinates from the hit's face coordinates; mip level from the sample's
    # footprint (metres per sample z |r| / f, stretched by 1/sqrt(cos) on tilted faces).
    fsel = np.flatnonzero(fm)
    fid = idf[fsel].astype(np.intp) - 1
    g = vf["idx"]
    su, sv = scene.tex_su[g], scene.tex_sv[g]
    off_u = (scene.tex_u0[g] - vf["sa0"] * su).astype(np.float32)
    off_v = (scene.tex_v0[g] - vf["sb0"] * sv).astype(np.float32)
    lam_off = np.log2(np.sqrt(su * sv) / (grid.f_ss * np.sqrt(np.abs(vf["h"])))).astype(np.float32)
    su32, sv32 = su.astype(np.float32), sv.astype(np.float32)
    ri = sel[fsel]
    uf = sq0[fsel] * np.take(su32, fid) + np.take(off_u, fid)
    vfc = sq1[fsel] * np.take(sv32, fid) + np.take(off_v, fid)
    lam_f = np.take(lam_off, fid) + grid.lr15[ri] - lw[fsel] + lam_extra[fsel]

    # Ground: world hit -> road coordinates -> strip chunk, or the off-road tile.
    gsel = np.flatnonzero(gm)
    ri = sel[gsel]
    t_g = 1.0 / wf[gsel]
    X, Y = grid.Xf[ri], grid.Yf[ri]
    R = R_wv.astype(np.float32)
    xw = np.float32(o[0]) + t_g * (R[0, 0] * X + R[0, 1] * Y + R[0, 2])
    zw = np.float32(o[2]) + t_g * (R[2, 0] * X + R[2, 1] * Y + R[2, 2])
    sd = _lookup_layout(scene.layout, scene.layout_origin, xw, zw)
    strip = scene.strip
    s_r, d_r = sd[:, 0], sd[:, 1]
    on_strip = (np.abs(d_r) < _STRIP_HALF_WIDTH_M - 0.05) & (s_r >= strip["s_lo"]) \
        & (s_r < strip["s_lo"] + strip["n"] * strip["chunk_m"])
    ch = np.clip(((s_r - strip["s_lo"]) * np.float32(1.0 / strip["chunk_m"])).astype(np.intp), 0, strip["n"] - 1)
    gen = scene.generic
    ug = np.where(on_strip, np.take(strip["u0"], ch) + (s_r - strip["s_lo"] - ch * strip["chunk_m"]) / strip["m"],
                  gen["u0"] + np.mod(xw / gen["m"], gen["n"])).astype(np.float32)
    vg = np.where(on_strip, np.take(strip["v0"], ch) + (d_r + _STRIP_HALF_WIDTH_M) / strip["m"],
                  gen["v0"] + np.mod(zw / gen["m"], gen["n"])).astype(np.float32)
    lam0 = np.float32(math.log2(1.0 / (grid.f_ss * math.sqrt(abs(h_ground)))))
    lam_g = np.where(on_strip, np.float32(-math.log2(strip["m"])), np.float32(-math.log2(gen["m"]))) \
        + lam0 + grid.lr15[ri] - lw[gsel] + lam_extra[gsel]

    # Sky: gradient by elevation plus a cloud layer at a fixed height, both functions of the
    # world direction only (infinitely far: no parallax, a pure-rotation cue).
    ksel = np.flatnonzero(km)
    ri = sel[ksel]
    X, Y = grid.Xf[ri], grid.Yf[ri]
    dx, dy, dz = (R[i, 0] * X + R[i, 1] * Y + R[i, 2] for i in range(3))
    norm = np.sqrt(dx * dx + dy * dy + dz * dz)
    sin_e = -dy / norm
    sky = scene.sky
    up = np.maximum(sin_e, np.float32(0.03))
    k_ = np.float32(sky["height"] / sky["m"]) / (norm * up)
    u_sky = (sky["u0"] + np.mod(dx * k_, sky["n"])).astype(np.float32)
    v_sky = (sky["v0"] + np.mod(dz * k_, sky["n"])).astype(np.float32)
    lam_s = np.log2(np.float32(sky["height"] / (grid.f_ss * sky["m"])) / up ** 1.5) + lam_extra[ksel]

    tex = atlas.sample(np.concatenate([uf, ug, u_sky]), np.concatenate([vfc, vg, v_sky]),
                       np.concatenate([lam_f, lam_g, lam_s]))
    nf, ng = len(fsel), len(gsel)
    inv = np.float32(1.0 / 255.0)
    col[fsel] = tex[:nf, :3] * np.take(scene.mult[g] * inv, fid, axis=0)
    col[gsel] = tex[nf:nf + ng, :3] * (scene.ground_mult * inv)
    ts = np.clip((sin_e + 0.05) / 0.6, 0, 1)[:, None] ** 0.7
    grad = sky["horizon"] + (sky["zenith"] - sky["horizon"]) * ts
    alpha = tex[nf + ng:, 3:4] * (inv * np.clip((sin_e[:, None] - 0.02) / 0.15, 0, 1))
    col[ksel] = grad + (tex[nf + ng:, :3] * inv - grad) * alpha

    img = col[:n_c]
    if ss > 1 and len(edge_idx):
        # Filter edge pixels from their window samples: sample index -> row of col.
        pos = np.zeros(grid.shape[0] * Ws, np.int64)
        pos[edge_idx] = np.arange(n_c, len(sel))
        er, ec = np.nonzero(edge)
        wts = (0.25, 0.5, 0.25) if ss == 2 else (1 / 3, 1 / 3, 1 / 3)
        acc = np.zeros((len(er), 3), np.float32)
        for dy in range(3):
            for dx in range(3):
                k = pos[(st * er + dy) * Ws + st * ec + dx]
                acc += np.float32(wts[dy] * wts[dx]) * np.take(col, k, axis=0)
        img[er * W + ec] = acc
    return img.reshape(H, W, 3)


@dataclass
class _Sensors:
    rig: Rig
    cam: _PinholeGrid
    lidar: _SphericalGrid | None
    max_range: float = 600.0


def _render_camera(scene: Scene, sensors: _Sensors, R_wc: np.ndarray, centre: np.ndarray, gain):
    grid = sensors.cam
    R_vw = R_wc.T
    vf = _view_faces(scene, R_vw, centre, sensors.max_range)
    bounds, wmax = _pinhole_bounds(vf, grid)
    n_g, h_g = _ground_plane(R_vw, centre)
    w, ids, sq = _cast(grid, vf, bounds, wmax, (n_g, h_g))
    img = _shade(scene, grid, vf, R_wc, centre, w, ids, sq, h_g) * np.float32(gain)
    img8 = np.clip(np.round(img * 255.0), 0, 255).astype(np.uint8)
    wc = grid.centres(w)
    with np.errstate(divide="ignore"):
        depth = np.where(wc > 0, 1.0 / wc, 0.0).astype(np.float32)
    return img8, depth


def _render_lidar(scene: Scene, sensors: _Sensors, R_wc: np.ndarray, c0: np.ndarray) -> np.ndarray:
    """Velodyne scan ``[N, 4]`` float32 (x, y, z metres in the Velodyne frame, reflectance)."""
    grid = sensors.lidar
    t_vr = sensors.rig.T_velo_to_rect
    R_wv = R_wc @ t_vr[:3, :3]                      # Velodyne -> world
    o = c0 + R_wc @ t_vr[:3, 3]
    R_vw = R_wv.T
    vf = _view_faces(scene, R_vw, o, LIDAR_MAX_RANGE_M + 20)
    bounds, wmax = _spherical_bounds(vf, grid)
    n_g, h_g = _ground_plane(R_vw, o)
    w, ids, _ = _cast(grid, vf, bounds, wmax, (n_g, h_g), want_sq=False)
    with np.errstate(divide="ignore"):
        rng_m = np.where(w > 0, 1.0 / w, np.inf)
    ok = (rng_m >= LIDAR_MIN_RANGE_M) & (rng_m <= LIDAR_MAX_RANGE_M)
    # Column-major (by azimuth, then beam) like a spinning scan.
    okT = ok.T
    r = rng_m.T[okT]
    pts = np.stack([grid.RX.T[okT] * r, grid.RY.T[okT] * r, grid.RZ.T[okT] * r], 1)
    idv = ids.T[okT].astype(np.int64)
    refl = np.empty(len(r), np.float32)
    face = idv > 0
    refl[face] = scene.refl[vf["idx"][idv[face] - 1]]
    gmask = idv == 0
    if gmask.any():
        pw = pts[gmask].astype(np.float64) @ R_wv.T + o
        sd = _lookup_layout(scene.layout, scene.layout_origin, pw[:, 0], pw[:, 2])
        ad = np.abs(sd[:, 1])
        refl[gmask] = np.where(ad < 5.7, 0.12, np.where(ad < 9.0, 0.28, 0.2))
    return np.concatenate([pts.astype(np.float32), refl[:, None]], 1)


def render_frame(scene: Scene, sensors: _Sensors, traj: Trajectory, k: int, gain=1.0, lidar=True):
    """Frame ``k``: (left uint8 [H, W, 3] RGB, right, camera-2 depth [H, W] m (0 = sky),
    Velodyne points [N, 4] or None)."""
    rig = sensors.rig
    R, c0 = traj.R_wc[k], traj.c0[k]
    left, depth = _render_camera(scene, sensors, R, c0 + R @ rig.centres[2], gain)
    right, _ = _render_camera(scene, sensors, R, c0 + R @ rig.centres[3], gain)
    pts = _render_lidar(scene, sensors, R, c0) if (lidar and sensors.lidar is not None) else None
    return left, right, depth, pts

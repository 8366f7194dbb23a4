"""The objects along the street: buildings, parked cars, street furniture and trees.

Every placer draws from the drive's one random stream, so the order in which
``scene.build_scene`` calls them (and the order of the draws inside each) fixes the bytes of
the dataset.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .atlas import _Atlas, _Region
from .faces import _box_faces, _FaceList
from .layout import _LAYOUT_CELL_M, _lookup_layout
from .textures import _bake_facade, _bake_simple, _facade_params, _fbm, _interval, _mix, _pulses, _rgb
from .trajectory import LANE_OFFSET_M


@dataclass
class Street:
    """What the placers share while a scene is built: the road's frames (centreline ``road``
    ``[M, 2]`` every 0.5 m, unit tangents ``tang`` and right normals ``right``), its road
    coordinates grid (for clearance tests), the atlas and face list being filled, the sun
    direction, the random stream and the object counts."""
    road: np.ndarray
    tang: np.ndarray
    right: np.ndarray
    layout: np.ndarray
    origin: tuple[float, float]
    f_ss: float                 # focal length in samples (pixels x supersampling)
    sun: np.ndarray
    atlas: _Atlas
    faces: _FaceList
    rng: np.random.Generator
    counts: dict

    @property
    def arc_len(self) -> float:
        return (len(self.road) - 1) * _LAYOUT_CELL_M

    def texel(self, dist: float) -> float:
        """Texel size (m): about 3 samples per texel at the face's nearest viewing distance
        (bilinear magnification is smooth), never finer than 3 cm nor coarser than 25 cm."""
        return float(np.clip(3.0 * max(dist, 1.0) / self.f_ss, 0.03, 0.25))

    def frame_at(self, s):
        i = int(np.clip(round(s / _LAYOUT_CELL_M), 0, len(self.road) - 1))
        return self.road[i], self.tang[i], self.right[i]

    def clearance(self, centre, along, ha, hc):
        """Min |d| of the footprint outline (sampled every 0.5 m)."""
        across = np.array([along[1], -along[0]])
        ts = np.linspace(-1, 1, max(3, int(2 * ha / 0.5) + 1))
        tc = np.linspace(-1, 1, max(3, int(2 * hc / 0.5) + 1))
        pts = np.concatenate([
            centre + np.outer(ts * ha, along) + hc * across, centre + np.outer(ts * ha, along) - hc * across,
            centre + np.outer(tc * hc, across) + ha * along, centre + np.outer(tc * hc, across) - ha * along])
        sd = _lookup_layout(self.layout, self.origin, pts[:, 0], pts[:, 1])
        return float(np.abs(sd[:, 1]).min())


def _building(st: Street, s0, width, side, setback, depth, height) -> None:
    rng, atlas = st.rng, st.atlas
    centre_s = s0 + width / 2
    c, t, r = st.frame_at(centre_s)
    centre = c + side * (setback + depth / 2) * r
    if st.clearance(centre, t, width / 2, depth / 2) < 8.6:
        st.counts["rejected"] += 1
        return
    p = _facade_params(rng, height)
    seed = int(rng.integers(2 ** 31))
    m_front = st.texel(setback - LANE_OFFSET_M if side > 0 else setback + LANE_OFFSET_M)
    m_side = st.texel(setback)
    m_back = float(np.clip(4 * m_front, 0.1, 0.25))

    def tex(kind, la, lb, p=p, seed=seed):
        facing_road = (kind == "front" and side > 0) or (kind == "back" and side < 0)
        m = m_front if facing_road else (m_side if kind in ("left", "right") else m_back)
        windows = facing_road or (kind in ("left", "right") and p["shops"])
        fseed = seed + ("front", "back", "left", "right").index(kind)

        def bake(xs, ys, mm, la=la, p=p, windows=windows, fseed=fseed):
            return _bake_facade(fseed, p, xs, ys, mm, la, windows)
        return (atlas.add(la, lb, m, bake), 0.0, 0.0)

    colour = np.ones(3)
    _box_faces(st.faces, centre, t, width / 2, depth / 2, -height, 0.0, tex, st.sun, colour, 0.35,
               skip=("top", "bottom"))
    st.counts["buildings"] += 1


def place_buildings(st: Street) -> None:
    """Facades at varying setbacks on both sides, with gaps, and a taller back row behind."""
    rng = st.rng
    for side in (-1, 1):
        s = -rng.uniform(0, 10)
        while s < st.arc_len:
            width = rng.uniform(7, 22)
            if rng.random() < 0.22:
                s += rng.uniform(4, 14)          # a gap: shows the back row, sky, ground
                continue
            _building(st, s, width, side, 9.0 + rng.uniform(0, 5.0), rng.uniform(8, 14), rng.uniform(5, 20))
            s += width + rng.uniform(0, 1.5)
        s = -rng.uniform(0, 20)
        while s < st.arc_len:                    # the taller back row, seen through the gaps
            width = rng.uniform(12, 30)
            _building(st, s, width, side, rng.uniform(26, 38), rng.uniform(10, 18), rng.uniform(10, 30))
            s += width + rng.uniform(2, 10)


_CAR_PALETTE = [(0.75, 0.1, 0.1), (0.15, 0.25, 0.6), (0.85, 0.85, 0.85), (0.2, 0.2, 0.22),
                (0.55, 0.56, 0.58), (0.2, 0.45, 0.25)]


def _car_variants(st: Street) -> list[tuple]:
    """Six car models (sizes, body and cabin textures) that all parked cars share."""
    rng, atlas = st.rng, st.atlas
    variants = []
    m_car = st.texel(3.0)
    for vi in range(6):
        length, width = rng.uniform(3.8, 4.6), rng.uniform(1.7, 1.85)
        body_h, cab_h = rng.uniform(0.85, 1.0), rng.uniform(0.45, 0.55)
        cab_len = length * rng.uniform(0.5, 0.6)
        colour = np.array(_CAR_PALETTE[vi]) * rng.uniform(0.9, 1.05)
        vseed = int(rng.integers(2 ** 31))

        def body_bake(xs, ys, mm, colour=colour, vseed=vseed, length=length, body_h=body_h):
            col = _rgb(colour, np.broadcast_shapes(xs.shape, ys.shape)) * \
                (1 + _fbm(vseed, xs, ys, (0.8, 0.3, 0.1), (0.05, 0.04, 0.03)))[..., None]
            # Side view: two wheels (discs) and a dark sill; harmless on the other faces too.
            for wx in (0.8, length - 0.8):
                dist = np.hypot(xs - wx, ys - body_h + 0.05)
                col = _mix(col, (0.06, 0.06, 0.06), np.clip((0.34 - dist) / mm + 0.5, 0, 1))
                col = _mix(col, (0.5, 0.5, 0.52), np.clip((0.16 - dist) / mm + 0.5, 0, 1))
            col = _mix(col, (0.1, 0.1, 0.1), _interval(ys, body_h - 0.22, 10, mm) * 0.7)
            col = _mix(col, (0.9, 0.9, 0.8), _interval(ys, 0.12, 0.22, mm) * 0.25)
            return col

        def cab_bake(xs, ys, mm, colour=colour, vseed=vseed):
            shape = np.broadcast_shapes(xs.shape, ys.shape)
            col = _rgb(colour, shape) * (1 + _fbm(vseed + 1, xs, ys, (0.5, 0.15), (0.04, 0.03)))[..., None]
            glass = _rgb((0.12, 0.14, 0.18), shape) * (1 + _fbm(vseed + 2, xs, ys, (0.6, 0.2), (0.25, 0.15)))[..., None]
            win = _interval(ys, 0.06, 0.42, mm) * np.clip(_pulses(xs, 1.1, 0.08, 0.95, mm), 0, 1)
            return col + (glass - col) * win[..., None]
        body = atlas.add(length + 0.2, max(length, body_h) + 0.2, m_car, body_bake)
        cab = atlas.add(max(cab_len, width) + 0.2, max(cab_len, cab_h, width) + 0.2, m_car, cab_bake)
        variants.append((length, width, body_h, cab_h, cab_len, body, cab))
    return variants


def place_cars(st: Street) -> None:
    """Cars parked along both kerbs, slightly askew, from six shared models."""
    rng = st.rng
    variants = _car_variants(st)
    for side in (-1, 1):
        s = rng.uniform(0, 6)
        while s < st.arc_len:
            if rng.random() < 0.45:
                length, width, body_h, cab_h, cab_len, body, cab = variants[int(rng.integers(6))]
                c, t, r = st.frame_at(s)
                d = side * rng.uniform(4.45, 4.75)
                yaw = rng.normal(0, 0.04)                  # not parked perfectly straight
                cy_, sy_ = math.cos(yaw), math.sin(yaw)
                t2 = np.array([t[0] * cy_ - t[1] * sy_, t[0] * sy_ + t[1] * cy_])
                centre = c + d * r
                if st.clearance(centre, t2, length / 2, width / 2) < 3.6:
                    st.counts["rejected"] += 1
                else:
                    tint = rng.uniform(0.85, 1.1)
                    texf = lambda kind, la, lb, reg=body: (reg, 0.1, 0.1)  # noqa: E731
                    _box_faces(st.faces, centre, t2, length / 2, width / 2, -body_h, 0.0, texf, st.sun,
                               np.ones(3) * tint, 0.6, skip=("bottom",))
                    off = rng.uniform(-0.1, 0.3)
                    ccen = centre + t2 * (off - 0.05 * length)
                    texc = lambda kind, la, lb, reg=cab: (reg, 0.1, 0.1)  # noqa: E731
                    _box_faces(st.faces, ccen, t2, cab_len / 2, width / 2 * 0.92, -body_h - cab_h, -body_h,
                               texc, st.sun, np.ones(3) * tint, 0.5, skip=("bottom",))
                    st.counts["cars"] += 1
            s += rng.uniform(5.5, 8.0)


@dataclass
class RoadsideTextures:
    pole: _Region
    signs: list[_Region]
    bark: _Region
    leaves: list[_Region]


def roadside_textures(st: Street) -> RoadsideTextures:
    """The textures every pole, sign and tree shares (three signs, three foliages)."""
    rng, atlas, texel = st.rng, st.atlas, st.texel
    m_pole = texel(4.5)
    pole_reg = atlas.add(2.0, 9.0, m_pole, lambda xs, ys, mm, r=int(rng.integers(2 ** 31)): _bake_simple(
        r, xs, ys, (0.45, 0.46, 0.47), (1.0, 0.3, 0.1), (0.08, 0.06, 0.05))
        * (1 + 0.15 * _pulses(ys, 1.7, 0.0, 0.1, mm))[..., None])
    sign_regs = []
    for col, col2 in (((0.1, 0.25, 0.7), (0.9, 0.9, 0.9)), ((0.8, 0.1, 0.1), (0.92, 0.92, 0.9)),
                      ((0.9, 0.75, 0.1), (0.15, 0.15, 0.15))):
        def sign_bake(xs, ys, mm, col=col, col2=col2):
            shape = np.broadcast_shapes(xs.shape, ys.shape)
            base = _rgb(col, shape)
            ring = np.clip((0.26 - np.hypot(xs - 0.35, ys - 0.35)) / mm + 0.5, 0, 1) \
                - np.clip((0.17 - np.hypot(xs - 0.35, ys - 0.35)) / mm + 0.5, 0, 1)
            bar = _interval(ys, 0.31, 0.39, mm) * _interval(xs, 0.18, 0.52, mm)
            return _mix(base, col2, np.clip(ring + bar, 0, 1))
        sign_regs.append(atlas.add(0.7, 0.7, texel(5.0), sign_bake))
    bark = atlas.add(1.5, 3.0, texel(6.0), lambda xs, ys, mm, r=int(rng.integers(2 ** 31)): _bake_simple(
        r, xs, ys, (0.33, 0.25, 0.18), (0.6, 0.2, 0.07), (0.1, 0.1, 0.08)))
    leaves = []
    for li in range(3):
        def leaf_bake(xs, ys, mm, r=int(rng.integers(2 ** 31)), li=li):
            shape = np.broadcast_shapes(xs.shape, ys.shape)
            g = _fbm(r, xs, ys, (1.2, 0.5, 0.22, 0.1), (0.18, 0.16, 0.14, 0.1))
            base = _rgb(((0.20, 0.36, 0.15), (0.26, 0.40, 0.12), (0.18, 0.30, 0.17))[li], shape)
            return base * (1 + g)[..., None]
        leaves.append(atlas.add(4.2, 4.2, texel(6.0), leaf_bake))
    return RoadsideTextures(pole=pole_reg, signs=sign_regs, bark=bark, leaves=leaves)


def place_street_furniture(st: Street, side: int, tex: RoadsideTextures) -> None:
    """Poles on one side (-1 left, 1 right), each with a lamp arm and head reaching over the
    road, and some with a sign."""
    rng, faces, sun = st.rng, st.faces, st.sun
    s = rng.uniform(0, 20)
    while s < st.arc_len:
        c, t, r = st.frame_at(s)
        d = side * 6.3
        centre = c + d * r
        if st.clearance(centre, t, 1.0, 1.0) >= 5.2:
            h = rng.uniform(5.5, 8.0)
            texp = lambda kind, la, lb, h=h: (tex.pole, 0.0, 9.0 - lb if lb < 9 else 0.0)  # noqa: E731
            _box_faces(faces, centre, t, 0.09, 0.09, -h, 0.0, texp, sun, np.ones(3), 0.5, skip=("bottom",))
            # Lamp arm over the kerb side of the road and a lamp head.
            arm_c = centre - side * 0.8 * r
            _box_faces(faces, arm_c, t, 0.06, 0.8, -h, -h + 0.12, texp, sun, np.ones(3), 0.5)
            head_c = centre - side * 1.5 * r
            _box_faces(faces, head_c, t, 0.25, 0.18, -h + 0.05, -h + 0.35, texp, sun,
                       np.ones(3) * 0.8, 0.5)
            if rng.random() < 0.4:
                sc = centre - side * 0.1 * r
                reg = tex.signs[int(rng.integers(3))]
                texs = lambda kind, la, lb, reg=reg: (reg, 0.0, 0.0)  # noqa: E731
                # The plate faces the traffic (normals along the road).
                _box_faces(faces, sc, t, 0.03, 0.35, -2.9, -2.2, texs, sun, np.ones(3), 0.9)
            st.counts["poles"] += 1
        else:
            st.counts["rejected"] += 1
        s += rng.uniform(18, 32)


def place_trees(st: Street, side: int, tex: RoadsideTextures) -> None:
    """Trees (a trunk and a box crown) on one side, behind the poles."""
    rng, faces, sun = st.rng, st.faces, st.sun
    s = rng.uniform(5, 15)
    while s < st.arc_len:
        if rng.random() < 0.5:
            c, t, r = st.frame_at(s)
            centre = c + side * rng.uniform(7.2, 8.0) * r
            crown = rng.uniform(1.2, 2.0)
            if st.clearance(centre, t, crown, crown) >= 5.0:
                trunk_h = rng.uniform(2.3, 3.0)
                top = trunk_h + rng.uniform(2.5, 4.0)
                texb = lambda kind, la, lb: (tex.bark, 0.0, 0.0)  # noqa: E731
                _box_faces(faces, centre, t, 0.15, 0.15, -trunk_h, 0.0, texb, sun, np.ones(3), 0.3,
                           skip=("bottom", "top"))
                reg = tex.leaves[int(rng.integers(3))]
                texl = lambda kind, la, lb, reg=reg: (reg, 0.0, 0.0)  # noqa: E731
                _box_faces(faces, centre, t, crown, crown, -top, -trunk_h, texl, sun, np.ones(3), 0.25)
                st.counts["trees"] += 1
            else:
                st.counts["rejected"] += 1
        s += rng.uniform(9, 16)

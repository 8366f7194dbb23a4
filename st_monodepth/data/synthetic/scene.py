"""The street scene of one drive: the placers, the texel budget, ground and sky textures, and
the face arrays the renderer reads."""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .atlas import _ATLAS_WIDTH, _Atlas, _GUTTER, _Region
from .config import SyntheticConfig
from .faces import _DOWN, _FaceList
from .layout import _LAYOUT_CELL_M, _LAYOUT_RADIUS_M, _layout_map
from .placers import Street, place_buildings, place_cars, place_street_furniture, place_trees, roadside_textures
from .textures import _bake_clouds, _bake_generic_ground, _bake_ground_strip
from .trajectory import Trajectory

_STRIP_HALF_WIDTH_M = 12.0  # the (s, d) road texture covers |d| < this
_ATLAS_BUDGET = 32e6        # texels per drive (4 bytes each, plus half again for the mips)


@dataclass
class Scene:
    """Everything the renderer needs for one drive (world coordinates, metres)."""
    p0: np.ndarray          # [F, 3] face corner
    a: np.ndarray           # [F, 3] unit s axis
    b: np.ndarray           # [F, 3] unit q axis
    n: np.ndarray           # [F, 3] outward unit normal
    la: np.ndarray          # [F] extent along a
    lb: np.ndarray          # [F] extent along b
    tex_u0: np.ndarray      # [F] atlas u of s = 0
    tex_v0: np.ndarray
    tex_su: np.ndarray      # [F] texels per metre along s
    tex_sv: np.ndarray
    mult: np.ndarray        # [F, 3] constant colour factor (shading x tint)
    refl: np.ndarray        # [F] lidar reflectance
    atlas: _Atlas
    layout: np.ndarray      # [Hl, Wl, 2] float32 (s, d) road coordinates on a 0.5 m grid
    layout_origin: tuple[float, float]
    strip: dict             # ground strip chunks
    generic: dict           # off-road ground tile
    sky: dict               # cloud tile + colours
    ground_mult: np.ndarray
    n_objects: dict

    def __post_init__(self):
        centre = self.p0 + 0.5 * (self.la[:, None] * self.a + self.lb[:, None] * self.b)
        self.centre_xz = centre[:, [0, 2]]
        self.radius = float(0.5 * np.hypot(self.la, self.lb).max()) if len(self.la) else 0.0


def build_scene(traj: Trajectory, cfg: SyntheticConfig, rng: np.random.Generator) -> Scene:
    """Street scene along the drive's road: facades at varying setbacks on both sides (with
    gaps and a taller back row), parked cars, poles with lamps and signs, trees, the road
    surface in road coordinates, off-road ground and a cloud layer. Objects whose footprint
    would come closer to the centreline than their class allows (e.g. inside tight turns) are
    dropped, so the vehicle never drives into anything."""
    road = traj.road
    layout, origin = _layout_map(road, _LAYOUT_CELL_M, _LAYOUT_RADIUS_M)
    tang = np.gradient(road, axis=0)
    tang /= np.linalg.norm(tang, axis=1, keepdims=True)
    right = np.stack([tang[:, 1], -tang[:, 0]], 1)
    f_ss = max(cfg.fx, cfg.fy) * cfg.supersample
    st = Street(road=road, tang=tang, right=right, layout=layout, origin=origin, f_ss=f_ss,
                sun=_sun_direction(rng), atlas=_Atlas(), faces=_FaceList(), rng=rng,
                counts=dict(buildings=0, cars=0, poles=0, trees=0, rejected=0))
    place_buildings(st)
    place_cars(st)
    roadside = roadside_textures(st)
    for side in (-1, 1):        # one side's poles, then its trees: the order of the random draws
        place_street_furniture(st, side, roadside)
        place_trees(st, side, roadside)
    ground = _add_ground_and_sky(st, _fit_texel_budget(st.atlas, st.arc_len, f_ss))
    st.atlas.build()
    ground_shade = 0.62 + 0.38 * max(0.0, float(st.sun @ _DOWN))
    return Scene(**_face_arrays(st.faces), atlas=st.atlas, layout=layout, layout_origin=origin,
                 **ground.scene_fields(), ground_mult=np.float32([ground_shade] * 3), n_objects=st.counts)


def _sun_direction(rng: np.random.Generator) -> np.ndarray:
    """Unit direction the sunlight travels (downward), from a random elevation and azimuth."""
    sun_el, sun_az = rng.uniform(0.5, 1.0), rng.uniform(0, 2 * np.pi)
    sun = -np.array([math.cos(sun_el) * math.sin(sun_az), -math.sin(sun_el), math.cos(sun_el) * math.cos(sun_az)])
    return sun / np.linalg.norm(sun)


def _fit_texel_budget(atlas: _Atlas, arc_len: float, f_ss: float) -> float:
    """The road strip's texel size (m), after coarsening every texture uniformly if the atlas
    would exceed _ATLAS_BUDGET texels: long drives or large images would make it huge (and
    cv2.remap addresses at most 32767 rows)."""
    m_g = float(np.clip(4.0 * 5.0 / f_ss, 0.04, 0.12))
    strip_rows = 2 * _STRIP_HALF_WIDTH_M / m_g + 2 * _GUTTER
    need = atlas.texels() + (arc_len / m_g + 2 * _GUTTER) * strip_rows + 2e6
    if need > _ATLAS_BUDGET:
        f = math.sqrt(need / _ATLAS_BUDGET) * 1.05
        for r in atlas.regions:
            w_m, h_m = r.nx * r.m, r.ny * r.m
            r.m *= f
            r.nx, r.ny = max(1, int(math.ceil(w_m / r.m - 1e-6))), max(1, int(math.ceil(h_m / r.m - 1e-6)))
        m_g *= f
    return m_g


@dataclass
class _GroundTextures:
    """The atlas regions of the road strip chunks, the off-road tile and the cloud tile."""
    chunks: list[_Region]
    chunk_m: float
    m: float
    s_lo: float
    generic: _Region
    generic_m: float
    generic_period: float
    clouds: _Region
    cloud_m: float
    cloud_period: float

    def scene_fields(self) -> dict:
        """The Scene's ``strip``, ``generic`` and ``sky`` (atlas positions: after the build)."""
        g, c = self.generic, self.clouds
        return dict(
            strip=dict(chunk_m=self.chunk_m, m=self.m, s_lo=self.s_lo, n=len(self.chunks),
                       u0=np.array([r.u0 for r in self.chunks], np.float32),
                       v0=np.array([r.v0 for r in self.chunks], np.float32)),
            generic=dict(m=self.generic_m, period=self.generic_period, u0=g.u0, v0=g.v0, n=g.nx),
            sky=dict(m=self.cloud_m, period=self.cloud_period, u0=c.u0, v0=c.v0, n=c.nx, height=1500.0,
                     zenith=np.float32([0.30, 0.47, 0.80]), horizon=np.float32([0.74, 0.80, 0.88])))


def _add_ground_and_sky(st: Street, m_g: float) -> _GroundTextures:
    """Add the ground and sky textures: the road strip in (s, d) at texel size ``m_g``, baked
    once and cut into atlas-wide chunks, the off-road tile and the cloud tile."""
    rng, atlas, arc_len = st.rng, st.atlas, st.arc_len
    strip_seed = int(rng.integers(2 ** 31))
    chunk_texels = _ATLAS_WIDTH - 2 * _GUTTER
    chunk_m = chunk_texels * m_g
    s_lo = 0.0
    n_chunks = max(1, int(math.ceil(arc_len / chunk_m)))
    chunk_regs = []
    strip_cache: dict = {}

    def strip_bake(xs, ys, mm, k):
        # One continuous bake of the whole strip, so chunk gutters hold exactly the content
        # of the neighbouring chunk (no seams at any mip level).
        if "full" not in strip_cache:
            width = (n_chunks - 1) * chunk_texels + _ATLAS_WIDTH
            sv = ((np.arange(width) - _GUTTER + 0.5) * mm + s_lo)[None, :]
            strip_cache["full"] = _bake_ground_strip(strip_seed, sv, ys - _STRIP_HALF_WIDTH_M, mm)
        return strip_cache["full"][:, k * chunk_texels:k * chunk_texels + xs.shape[1]]

    for k in range(n_chunks):
        length = min(chunk_m, arc_len - k * chunk_m + 1.0)
        chunk_regs.append(atlas.add(length, 2 * _STRIP_HALF_WIDTH_M, m_g,
                                    lambda xs, ys, mm, k=k: strip_bake(xs, ys, mm, k)))
    gen_period = 25.6
    gen_m = 0.05 if st.f_ss < 1200 else 0.025
    gseed = int(rng.integers(2 ** 31))
    generic = atlas.add(gen_period, gen_period, gen_m,
                        lambda xs, ys, mm: _bake_generic_ground(gseed, xs, ys, gen_period))
    cloud_period, cloud_m = 8192.0, 32.0
    cseed = int(rng.integers(2 ** 31))
    clouds = atlas.add(cloud_period, cloud_period, cloud_m,
                       lambda xs, ys, mm: _bake_clouds(cseed, xs, ys, cloud_period))
    return _GroundTextures(chunks=chunk_regs, chunk_m=chunk_m, m=m_g, s_lo=s_lo, generic=generic,
                           generic_m=gen_m, generic_period=gen_period, clouds=clouds, cloud_m=cloud_m,
                           cloud_period=cloud_period)


def _face_arrays(faces: _FaceList) -> dict:
    """The Scene's per-face arrays from the face list; texture mappings in atlas texels (so
    after the atlas build)."""
    rows = faces.rows
    regs = [r[6] for r in rows]
    return dict(
        p0=np.array([r[0] for r in rows]), a=np.array([r[1] for r in rows]), b=np.array([r[2] for r in rows]),
        n=np.array([r[3] for r in rows]), la=np.array([r[4] for r in rows]), lb=np.array([r[5] for r in rows]),
        tex_u0=np.array([g.u0 + r[7] / g.m for r, g in zip(rows, regs)]),
        tex_v0=np.array([g.v0 + r[8] / g.m for r, g in zip(rows, regs)]),
        tex_su=np.array([r[11] / g.m for r, g in zip(rows, regs)]),
        tex_sv=np.array([r[12] / g.m for r, g in zip(rows, regs)]),
        mult=np.array([r[9] for r in rows], np.float32), refl=np.array([r[10] for r in rows], np.float32))

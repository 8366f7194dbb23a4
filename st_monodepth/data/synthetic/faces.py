"""Textured planar rectangles, and upright boxes made of them."""
from __future__ import annotations

from typing import Callable

import numpy as np

from .atlas import _Region


class _FaceList:
    """Planar rectangles ``p0 + s a + q b``, ``0 <= s <= la``, ``0 <= q <= lb``, outward normal
    ``n`` (world, metres), each with a texture mapping and a constant colour factor."""

    def __init__(self):
        self.rows: list[tuple] = []

    def add(self, p0, a, b, n, la, lb, region: _Region, s_off, q_off, mult, refl, s_scale=1.0,
            q_scale=1.0):
        self.rows.append((np.asarray(p0, float), np.asarray(a, float), np.asarray(b, float),
                          np.asarray(n, float), float(la), float(lb), region, float(s_off), float(q_off),
                          np.asarray(mult, float), float(refl), float(s_scale), float(q_scale)))


_DOWN = np.array([0.0, 1.0, 0.0])


def _box_faces(faces: _FaceList, centre_xz, along_xz, half_along: float, half_across: float,
               y_top: float, y_bottom: float, tex: Callable[[str, float, float], tuple],
               sun: np.ndarray, colour, refl: float, skip: tuple[str, ...] = ()):
    """Add the faces of an upright box (ground-aligned, yawed along ``along_xz``).

    ``tex(kind, la, lb) -> (region, s_off, q_off)`` gives each face's texture, ``kind`` one of
    'front' (facing -across), 'back', 'left', 'right', 'top', 'bottom'. Vertical faces are
    parametrised with s to the right as seen from outside and q downward from the top edge.
    """
    u = np.array([along_xz[0], 0.0, along_xz[1]])
    v = np.array([along_xz[1], 0.0, -along_xz[0]])      # u rotated -90 deg about y: to the "right"
    c = np.array([centre_xz[0], 0.0, centre_xz[1]])
    hgt = y_bottom - y_top
    sides = {"front": (-v, half_across, 2 * half_along), "back": (v, half_across, 2 * half_along),
             "left": (-u, half_along, 2 * half_across), "right": (u, half_along, 2 * half_across)}
    for kind, (n, dist, width) in sides.items():
        if kind in skip:
            continue
        a = np.cross(n, _DOWN)                              # right, seen from outside
        p0 = c + n * dist - a * (0.5 * width) + np.array([0.0, y_top, 0.0])
        region, so, qo, *sc = tex(kind, width, hgt)
        shade = 0.62 + 0.38 * max(0.0, float(-n @ sun))
        faces.add(p0, a, _DOWN, n, width, hgt, region, so, qo, np.asarray(colour) * shade, refl, *sc)
    for kind, y, n in (("top", y_top, -_DOWN), ("bottom", y_bottom, _DOWN)):
        if kind in skip:
            continue
        p0 = c - u * half_along - v * half_across + np.array([0.0, y, 0.0])
        region, so, qo, *sc = tex(kind, 2 * half_along, 2 * half_across)
        shade = (0.62 + 0.38 * max(0.0, float(-n @ sun))) if kind == "top" else 0.5
        faces.add(p0, u, v, n, 2 * half_along, 2 * half_across, region, so, qo,
                  np.asarray(colour) * shade, refl, *sc)

"""Meshes of the 3D segment's membrane: a triangulated cylindrical tube and its end caps.

Pure geometry in the segment's rest frame (``s`` along the axis, ``y``, ``z`` across it);
:class:`jamgym.Segment` (``dim=3``) places particles on the vertices, bonds on the edges and
:meth:`World.add_pressure_surface` on the triangles.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from . import detmath as _dm
from ._checks import check_int, check_real

__all__ = ["TubeMesh", "tube_mesh", "cap_rings", "fan", "mesh_edges"]


class TubeMesh(NamedTuple):
    """A tube of ``n_rings + 1`` rings of ``n_around`` vertices.

    Attributes:
        points: ``(n_rings + 1) n_around`` vertices (s, y, z), m; ring ``k`` is rows
            ``k n_around ... (k + 1) n_around - 1``, at ``s = k length / n_rings``.
        triangles: (2 n_rings n_around, 3) vertex indices, counter-clockwise seen from
            outside (area-weighted normals point away from the axis).
        edges: (m, 2) unique vertex pairs of the triangles (ring and diagonal edges).
        n_around: vertices per ring.
        n_rings: number of ring gaps (rings - 1).
    """

    points: np.ndarray
    triangles: np.ndarray
    edges: np.ndarray
    n_around: int
    n_rings: int

    def ring(self, k: int) -> np.ndarray:
        """Vertex indices of ring ``k`` (negative counts from the tip), in angular order."""
        k = k % (self.n_rings + 1)
        return np.arange(k * self.n_around, (k + 1) * self.n_around)


def mesh_edges(triangles: np.ndarray) -> np.ndarray:
    """Unique undirected edges (sorted pairs) of a triangle list."""
    t = np.asarray(triangles, dtype=np.int64)
    e = np.concatenate([t[:, [0, 1]], t[:, [1, 2]], t[:, [2, 0]]])
    e.sort(axis=1)
    return np.unique(e, axis=0)


def tube_mesh(radius: float, length: float, n_around: int, n_rings: int) -> TubeMesh:
    """A tube of radius ``radius`` (m) from ``s = 0`` to ``s = length`` (m).

    Odd rings are turned by half a step, so with a ring spacing near
    ``sqrt(3)/2 x`` the chord the triangles are nearly equilateral (a triangular net).
    """
    radius = check_real("radius", radius, 0.0, None, lo_open=True)
    length = check_real("length", length, 0.0, None, lo_open=True)
    n = check_int("n_around", n_around, 3, 10**6)
    nr = check_int("n_rings", n_rings, 1, 10**6)
    k = np.repeat(np.arange(nr + 1), n)
    i = np.tile(np.arange(n), nr + 1)
    ang = 2.0 * math.pi * (i + 0.5 * (k % 2)) / n
    pts = np.stack([k * length / nr, radius * _dm.cos(ang), radius * _dm.sin(ang)], axis=1)
    tris = []
    for kk in range(nr):
        a0, b0 = kk * n, (kk + 1) * n
        for q in range(n):
            q1 = (q + 1) % n
            if kk % 2 == 0:  # the next ring is turned forward: apex between q and q + 1
                tris.append((a0 + q, a0 + q1, b0 + q))
                tris.append((a0 + q1, b0 + q1, b0 + q))
            else:  # this ring is turned forward
                tris.append((a0 + q, b0 + q1, b0 + q))
                tris.append((a0 + q, a0 + q1, b0 + q1))
    tris = np.array(tris, dtype=np.int64)
    tris = _orient_outward(pts, tris)
    return TubeMesh(pts, tris, mesh_edges(tris), n, nr)


def _orient_outward(pts: np.ndarray, tris: np.ndarray) -> np.ndarray:
    """Flip triangles whose normal points toward the axis (s)."""
    a, b, c = pts[tris[:, 0]], pts[tris[:, 1]], pts[tris[:, 2]]
    nrm = np.cross(b - a, c - a)
    centre = (a + b + c) / 3.0
    radial = centre.copy()
    radial[:, 0] = 0.0
    flip = (nrm * radial).sum(axis=1) < 0
    out = tris.copy()
    out[flip, 1], out[flip, 2] = tris[flip, 2], tris[flip, 1]
    return out


def cap_rings(inner: float, outer: float, spacing: float) -> np.ndarray:
    """Points (y, z) of concentric rings filling an end cap between radii ``inner`` and
    ``outer`` (exclusive: the membrane's own ring is at ``outer``), spaced about
    ``spacing`` (m) radially and around each ring."""
    inner = check_real("inner", inner, 0.0, None)
    outer = check_real("outer", outer, inner, None, lo_open=True)
    spacing = check_real("spacing", spacing, 0.0, None, lo_open=True)
    room = outer - inner
    n_r = int(math.floor(room / spacing + 1e-9))
    if n_r < 1:
        return np.zeros((0, 2))
    # rings from the membrane inward at even steps, the innermost at >= inner
    step = room / n_r
    pts = []
    for j in range(1, n_r + 1):
        rho = outer - j * step
        if rho < inner - 1e-12:
            break
        if rho < 1e-12:
            pts.append((0.0, 0.0))
            continue
        m = max(3, int(math.ceil(2.0 * math.pi * rho / spacing)))
        ang = 2.0 * math.pi * (np.arange(m) + 0.5 * (j % 2)) / m
        pts.extend(zip(rho * _dm.cos(ang), rho * _dm.sin(ang), strict=True))
    return np.array(pts, dtype=float).reshape(-1, 2)


def fan(centre: int, ring: np.ndarray, points: np.ndarray, outward) -> np.ndarray:
    """Triangles (centre, ring[i], ring[i+1]) closing a ring, oriented so that their
    normals point along ``outward`` (3-vector)."""
    ring = np.asarray(ring, dtype=np.int64)
    t = np.stack([np.full(len(ring), int(centre)), ring, np.roll(ring, -1)], axis=1)
    a, b, c = points[t[:, 0]], points[t[:, 1]], points[t[:, 2]]
    flip = (np.cross(b - a, c - a) @ np.asarray(outward, dtype=float)) < 0
    t[flip, 1], t[flip, 2] = t[flip, 2].copy(), t[flip, 1].copy()
    return t

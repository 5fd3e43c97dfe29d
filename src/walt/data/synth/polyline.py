"""Arc-length parametrised 2-D polylines: lane centerlines, boundaries and paths."""

from __future__ import annotations

import math
from bisect import bisect_left, bisect_right
from functools import cached_property

import numpy as np


def wrap(theta):
    return np.arctan2(np.sin(theta), np.cos(theta))


def clamp(x: float, lo: float, hi: float) -> float:
    """``float(np.clip(x, lo, hi))`` for one number (the same value, without array overhead)."""
    return float(min(max(x, lo), hi))


class Polyline:
    """A densely sampled 2-D path; ``at(s)`` interpolates pose by arc length ``s``."""

    def __init__(self, points: np.ndarray):
        pts = np.asarray(points, dtype=np.float64)
        keep = np.concatenate([[True], np.linalg.norm(np.diff(pts, axis=0), axis=1) > 1e-9])
        self.points = pts[keep]
        if len(self.points) < 2:
            raise ValueError("a polyline needs two distinct points")
        seg = np.diff(self.points, axis=0)
        self.seg_len = np.linalg.norm(seg, axis=1)
        self.s = np.concatenate([[0.0], np.cumsum(self.seg_len)])
        self.seg_heading = np.arctan2(seg[:, 1], seg[:, 0])
        # vertex headings: mean direction of the adjacent segments (unwrapped, so interpolation is smooth)
        h = np.unwrap(self.seg_heading)
        self.heading = np.concatenate([[h[0]], 0.5 * (h[:-1] + h[1:]), [h[-1]]])

    @property
    def length(self) -> float:
        return float(self.s[-1])

    @cached_property
    def _lists(self) -> tuple[list, list, list, list]:
        """Arc lengths, points, vertex headings and segment lengths as Python lists, for scalar lookups
        (``bisect`` gives ``np.searchsorted``'s index; the arithmetic is the same IEEE arithmetic)."""
        return self.s.tolist(), self.points.tolist(), self.heading.tolist(), self.seg_len.tolist()

    @classmethod
    def resampled(cls, points: np.ndarray, step: float = 0.5) -> Polyline:
        line = cls(points)
        n = max(int(np.ceil(line.length / step)), 1)
        return cls(line.xy(np.linspace(0.0, line.length, n + 1)))

    def xy(self, s) -> np.ndarray:
        s = np.clip(np.asarray(s, dtype=np.float64), 0.0, self.length)
        return np.stack([np.interp(s, self.s, self.points[:, 0]), np.interp(s, self.s, self.points[:, 1])], -1)

    @property
    def arc_list(self) -> list[float]:
        """The vertices' arc lengths as a list (for ``bisect``)."""
        return self._lists[0]

    def point(self, s: float) -> tuple[float, float]:
        """``xy`` for one arc length, as floats: ``np.interp``'s arithmetic (the segment's slope times
        the offset from its start, exact at vertices and the end) without array overhead."""
        arc, points, _, _ = self._lists
        s = min(max(float(s), 0.0), arc[-1])
        j = bisect_right(arc, s) - 1
        if j == len(arc) - 1 or arc[j] == s:
            return tuple(points[j])
        (x0, y0), (x1, y1) = points[j], points[j + 1]
        ds = arc[j + 1] - arc[j]
        return (x1 - x0) / ds * (s - arc[j]) + x0, (y1 - y0) / ds * (s - arc[j]) + y0

    def at(self, s) -> np.ndarray:
        """(..., 3) poses x, y, heading at arc length ``s`` (clamped to the ends)."""
        s = np.clip(np.asarray(s, dtype=np.float64), 0.0, self.length)
        return np.concatenate([self.xy(s), wrap(np.interp(s, self.s, self.heading))[..., None]], -1)

    def curvature(self) -> np.ndarray:
        """(N,) signed curvature at the vertices (left turns positive)."""
        h = np.unwrap(self.heading)
        return np.gradient(h, self.s) if len(h) > 2 else np.zeros_like(h)

    def project(self, xy: np.ndarray, near: float | None = None, window: float = 15.0) -> tuple[np.ndarray, np.ndarray]:
        """Arc length and signed lateral offset (left positive) of points (..., 2) on the polyline.

        ``near`` restricts the search to arc lengths within ``window`` metres of it (fast tracking).
        """
        q = np.asarray(xy, dtype=np.float64)
        flat = q.reshape(-1, 2)
        lo, hi = self._window(near, window)
        a = self.points[lo:hi]
        d = self.points[lo + 1 : hi + 1] - a
        seg2 = self.seg_len[lo:hi] ** 2
        rel = flat[:, None, :] - a[None]  # (Q, S, 2)
        t = np.clip(np.einsum("qsk,sk->qs", rel, d) / seg2[None], 0.0, 1.0)
        diff = rel - t[..., None] * d[None]
        dist2 = np.einsum("qsk,qsk->qs", diff, diff)
        k = dist2.argmin(axis=1)
        rows = np.arange(len(flat))
        s = self.s[lo + k] + t[rows, k] * self.seg_len[lo + k]
        cross = d[k, 0] * rel[rows, k, 1] - d[k, 1] * rel[rows, k, 0]
        lateral = np.sign(cross) * np.sqrt(dist2[rows, k])
        return s.reshape(q.shape[:-1]), lateral.reshape(q.shape[:-1])

    def _window(self, near: float | None, window: float) -> tuple[int, int]:
        """The segments ``project`` searches: all, or those within ``window`` metres of arc length ``near``."""
        arc = self._lists[0]
        if near is None:
            return 0, len(arc) - 1
        return max(bisect_left(arc, near - window) - 1, 0), min(bisect_left(arc, near + window) + 1, len(arc) - 1)

    @cached_property
    def _segments(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Segment vectors (x, y) and squared lengths, for ``project_point``."""
        d = np.diff(self.points, axis=0)
        return d[:, 0].copy(), d[:, 1].copy(), self.seg_len**2

    def project_point(self, x: float, y: float, near: float | None = None, window: float = 15.0) -> tuple[float, float]:
        """``project`` of one point (x, y), as floats: the same arithmetic without the batch axes."""
        arc, _, _, seg_len = self._lists
        lo, hi = self._window(near, window)
        dx, dy, seg2 = (v[lo:hi] for v in self._segments)
        rx, ry = x - self.points[lo:hi, 0], y - self.points[lo:hi, 1]
        t = np.minimum(np.maximum((rx * dx + ry * dy) / seg2, 0.0), 1.0)
        ex, ey = rx - t * dx, ry - t * dy
        dist2 = ex * ex + ey * ey
        k = int(dist2.argmin())
        s = arc[lo + k] + float(t[k]) * seg_len[lo + k]
        cross = float(dx[k]) * float(ry[k]) - float(dy[k]) * float(rx[k])
        side = 1.0 if cross > 0.0 else -1.0 if cross < 0.0 else 0.0
        return s, side * math.sqrt(float(dist2[k]))

    def pose(self, s: float) -> tuple[float, float, float]:
        """``at`` for one arc length, without array overhead."""
        arc, points, heading, seg_len = self._lists
        s = min(max(float(s), 0.0), arc[-1])
        k = min(bisect_right(arc, s) - 1, len(seg_len) - 1)
        u = (s - arc[k]) / seg_len[k]
        (x0, y0), (x1, y1) = points[k], points[k + 1]
        h = heading[k] + u * (heading[k + 1] - heading[k])
        return x0 + u * (x1 - x0), y0 + u * (y1 - y0), float(np.arctan2(math.sin(h), math.cos(h)))

    def offset(self, d: float) -> Polyline:
        """The parallel curve ``d`` metres to the left (negative: right)."""
        normal = np.stack([-np.sin(self.heading), np.cos(self.heading)], -1)
        return Polyline(self.points + d * normal)

    def slice(self, s0: float, s1: float, step: float = 0.5) -> Polyline:
        s0, s1 = max(0.0, s0), min(self.length, s1)
        n = max(int(np.ceil((s1 - s0) / step)), 1)
        return Polyline(self.xy(np.linspace(s0, s1, n + 1)))

    def reversed(self) -> Polyline:
        return Polyline(self.points[::-1])

    def concat(self, other: Polyline) -> Polyline:
        return Polyline(np.concatenate([self.points, other.points]))


def reference_line(start: np.ndarray, pieces: list[tuple], step: float = 0.5) -> Polyline:
    """A road reference line from ``start`` (x, y, heading) through pieces.

    ``("straight", length)`` or ``("arc", radius, angle)`` (angle > 0 turns left).
    """
    x, y, h = (float(v) for v in start)
    pts = [(x, y)]
    for piece in pieces:
        if piece[0] == "straight":
            n = max(int(np.ceil(piece[1] / step)), 1)
            for k in range(1, n + 1):
                d = piece[1] * k / n
                pts.append((x + d * np.cos(h), y + d * np.sin(h)))
            x, y = pts[-1]
        elif piece[0] == "arc":
            radius, angle = float(piece[1]), float(piece[2])
            n = max(int(np.ceil(radius * abs(angle) / step)), 1)
            cx, cy = x - np.sign(angle) * radius * np.sin(h), y + np.sign(angle) * radius * np.cos(h)
            phi0 = np.arctan2(y - cy, x - cx)
            for k in range(1, n + 1):
                phi = phi0 + angle * k / n
                pts.append((cx + radius * np.cos(phi), cy + radius * np.sin(phi)))
            x, y = pts[-1]
            h = h + angle
        else:
            raise ValueError(f"unknown reference-line piece {piece[0]!r}")
    return Polyline(np.array(pts))


def bezier(p0: np.ndarray, p1: np.ndarray, step: float = 0.5) -> Polyline:
    """A cubic Bezier between poses p0 and p1 (x, y, heading), tangent to both."""
    a, b = np.asarray(p0[:2], float), np.asarray(p1[:2], float)
    dist = np.linalg.norm(b - a)
    k = dist * 0.45
    c0 = a + k * np.array([np.cos(p0[2]), np.sin(p0[2])])
    c1 = b - k * np.array([np.cos(p1[2]), np.sin(p1[2])])
    t = np.linspace(0.0, 1.0, max(int(np.ceil(dist * 1.6 / step)), 8))[:, None]
    pts = (1 - t) ** 3 * a + 3 * (1 - t) ** 2 * t * c0 + 3 * (1 - t) * t**2 * c1 + t**3 * b
    return Polyline.resampled(pts, step)

"""Keep-in rows (qpmpc/geometry.py ``tube_rows``) against the contract's tube, computed here
independently: the union over segments of the points whose distance to the clamped segment is at
most the keep-in radius linearly interpolated at the clamped projection (past the last point, the
ball of its radius). Promise: every point satisfying a stage's rows is inside that tube, also past
segment ends, past the last point, around corners and on steep tapers; and the polygon is never
empty (the prediction's own axis point satisfies the rows)."""

from __future__ import annotations

import numpy as np
import pytest

from qpmpc.geometry import TUBE_REACH, Polyline, tube_rows

N_POINTS = 10_000


def true_tube_excess(points: np.ndarray, radii: np.ndarray, p: np.ndarray) -> np.ndarray:
    """Distance of each ``p`` outside the tube (< 0 inside), segment by segment, in plain loops."""
    out = np.full(len(p), np.inf)
    for i in range(len(points) - 1):
        a, b = points[i], points[i + 1]
        ab = b - a
        tau = np.clip((p - a) @ ab / (ab @ ab), 0.0, 1.0)
        d = np.linalg.norm(p - (a + tau[:, None] * ab), axis=1)
        out = np.minimum(out, d - ((1.0 - tau) * radii[i] + tau * radii[i + 1]))
    return out


# a corner of 90 degrees, a sharp one of ~150 degrees, a shallow bend, a steep taper (0.35 -> 3.0 m
# over 1 m) and its reverse, then a last point
POINTS = np.array([[0.0, 0, 0], [3.0, 0, 0], [3.0, 2.5, 0], [0.8, 1.3, 0.4], [0.8, 1.3, 2.4],
                   [0.8, 2.3, 2.4], [0.8, 3.3, 2.4], [2.0, 3.3, 3.0]])
RADII = np.array([0.6, 0.5, 0.8, 0.4, 0.35, 3.0, 0.35, 0.5])


def _samples(rng, n):
    """Points concentrated where a line prism leaks: past every segment end (both ways, into the
    neighbouring leg and beyond the last point), around the corners, and around the tapers."""
    P, R = POINTS, RADII
    S = len(P) - 1
    kind = rng.integers(0, 3, n)
    seg = rng.integers(0, S, n)
    a, b = P[seg], P[seg + 1]
    ax = (b - a) / np.linalg.norm(b - a, axis=1, keepdims=True)
    L = np.linalg.norm(b - a, axis=1)
    # kind 0: near an end of the segment (axially within +-1.5 end radii of it), kind 1: around a
    # vertex in every direction, kind 2: anywhere along the segment, just inside/outside its radius
    end = rng.integers(0, 2, n)
    r_end = np.where(end == 1, R[seg + 1], R[seg])
    s0 = np.where(end == 1, L, 0.0) + rng.uniform(-1.5, 1.5, n) * r_end
    s2 = rng.uniform(-0.2, 1.2, n) * L
    s = np.where(kind == 0, s0, s2)
    lat_dir = rng.normal(size=(n, 3))
    lat_dir -= np.einsum("ni,ni->n", lat_dir, ax)[:, None] * ax
    lat_dir /= np.linalg.norm(lat_dir, axis=1, keepdims=True)
    r_here = np.interp(np.clip(s / L, 0, 1), [0, 1], [0, 1]) * (R[seg + 1] - R[seg]) + R[seg]
    lat = rng.uniform(0.0, 1.3, n) * np.maximum(r_here, r_end)
    pts = a + s[:, None] * ax + lat[:, None] * lat_dir
    vtx = P[rng.integers(0, len(P), n)]
    rv = R[np.argmin(np.linalg.norm(P[None] - vtx[:, None], axis=2), axis=1)]
    d = rng.normal(size=(n, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    around = vtx + d * (rng.uniform(0.0, 1.4, n) * rv)[:, None]
    pts = np.where((kind == 1)[:, None], around, pts)
    return pts


@pytest.mark.parametrize("seed", [0, 1])
@pytest.mark.parametrize("shrink", [0.0, 0.02])
def test_points_satisfying_the_rows_are_inside_the_true_tube(seed, shrink):
    """10,000 seeded points, each checked against the rows of every segment, linearized at a
    prediction near the point (the rows depend on the prediction through its axial window):
    zero points satisfy a stage's rows while lying outside the true tube."""
    rng = np.random.default_rng(900 + seed)
    path = Polyline(POINTS, RADII)
    pts = _samples(rng, N_POINTS)
    excess = true_tube_excess(POINTS, RADII, pts)
    n_sat = 0
    n_out = 0
    for s in range(path.n_segments):
        # predictions: the point itself, moved by up to 0.6 m (so windows cover it or not)
        pbar = pts + rng.uniform(-0.6, 0.6, pts.shape)
        D, e = tube_rows(pbar, np.full(N_POINTS, s), path, 8, shrink=shrink)
        sat = np.all(np.einsum("nki,ni->nk", D, pts) <= e, axis=1)
        n_sat += int(sat.sum())
        n_out += int((sat & (excess > 1e-12)).sum())
        assert not np.any(sat & (excess > 1e-12)), (
            f"segment {s}: {int((sat & (excess > 1e-12)).sum())} points satisfy the rows but lie outside the tube, "
            f"worst {excess[sat].max():.3g} m")
        if shrink:
            assert np.all(excess[sat] <= -shrink + 1e-12)
    assert n_out == 0
    # not vacuous: many points do satisfy some stage's rows, and many outside the tube exist
    assert n_sat > 3000
    assert np.sum(excess > 0) > 1000


def test_rows_are_not_a_prism_past_the_last_point_or_a_corner():
    """The two leaks of the old line-prism rows (issue 9, item 1): a point 3 m past the last point
    on the axis, and a point just past a 90-degree corner on the outside."""
    P = np.array([[0.0, 0, 0], [2.0, 0, 0], [2.0, 2.0, 0]])
    path = Polyline(P, np.array([1.0, 1.0, 1.0]))
    # the last segment, linearized at the last point: the point 3 m past it violates a row
    D, e = tube_rows(np.array([[2.0, 2.0, 0.0]]), np.array([1]), path, 8)
    far = np.array([2.0, 5.0, 0.0])
    assert np.max(D[0] @ far - e[0]) > 0.5
    # the first segment linearized at the corner; a point just past the corner, on the outside
    D, e = tube_rows(np.array([[2.0, 0.0, 0.0]]), np.array([0]), path, 8)
    out = np.array([2.75, -0.75, 0.0])      # 1.06 m from the corner: outside both legs' tubes
    assert true_tube_excess(P, path.radii, out[None])[0] > 0.05
    assert np.max(D[0] @ out - e[0]) > 0.0


@pytest.mark.parametrize("r0, r1", [(0.35, 3.0), (3.0, 0.35), (0.35, 0.35), (1.0, 0.2)])
def test_steep_taper_polygon_is_never_empty(r0, r1):
    """A taper of 0.35 -> 3.0 m over 1 m (issue 9, item 2): for predictions anywhere along the
    segment (and a little past its ends) the axis point at the prediction's projection satisfies
    every row with room to spare, i.e. the polygon is not empty; and the rows stay inside."""
    P = np.array([[0.0, 0, 0], [1.0, 0, 0]])
    path = Polyline(P, np.array([r0, r1]))
    s = np.linspace(-0.1, 1.1, 61)
    pbar = np.c_[s, np.full(61, 0.05), np.zeros(61)]
    for shrink in (0.0, 0.02):
        D, e = tube_rows(pbar, np.zeros(61, dtype=int), path, 8, shrink=shrink)
        axis_pt = np.c_[np.clip(s, -0.25 * r0, 1.0 + 0.25 * r1), np.zeros(61), np.zeros(61)]
        room = e - np.einsum("nki,ni->nk", D, axis_pt)
        # the polygon rows' room is the apothem: >= (min radius - shrink) cos(pi/8) > 0
        assert np.all(room[:, :8] >= (min(r0, r1) * np.sqrt(1 - 0.25**2) - shrink) * np.cos(np.pi / 8) - 1e-12)
        assert np.all(room[:, 8:] >= -1e-12)
    # conservative on the taper: dense points satisfying a stage's rows are inside the true tube
    rng = np.random.default_rng(5)
    w = 1.1 * max(r0, r1)
    pts = rng.uniform([-0.5 * w, -w, -w], [1.0 + 0.5 * w, w, w], (N_POINTS, 3))
    ex = true_tube_excess(P, path.radii, pts)
    D, e = tube_rows(pbar, np.zeros(61, dtype=int), path, 8)
    n = 0
    for k in range(0, 61, 3):
        sat = np.all(pts @ D[k].T <= e[k], axis=1)
        n += int(sat.sum())
        assert not np.any(sat & (ex > 1e-12)), ex[sat].max()
    assert n > 200


def test_window_covers_the_prediction_and_its_reach():
    """A prediction inside the segment is at least ``TUBE_REACH`` from both axial rows unless an
    end (plus its end-ball allowance) is nearer."""
    P = np.array([[0.0, 0, 0], [4.0, 0, 0]])
    path = Polyline(P, np.array([1.0, 1.0]))
    s = np.array([0.2, 2.0, 3.9])
    D, e = tube_rows(np.c_[s, np.zeros(3), np.zeros(3)], np.zeros(3, dtype=int), path, 8)
    np.testing.assert_allclose(e[:, 8], np.minimum(s + TUBE_REACH, 4.25))
    np.testing.assert_allclose(-e[:, 9], np.maximum(s - TUBE_REACH, -0.25))
    # the middle one has the full radius; the one reaching 0.25 m past the end ball the section
    np.testing.assert_allclose(e[1, :8] - D[1, :8] @ np.array([2.0, 0, 0]), np.cos(np.pi / 8))
    np.testing.assert_allclose(e[2, :8] - D[2, :8] @ np.array([3.9, 0, 0]), np.sqrt(1 - 0.25**2) * np.cos(np.pi / 8))

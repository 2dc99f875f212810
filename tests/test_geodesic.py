"""Geodesic distances over a depth mask (tracker.fit.geodesic): the compiled Dijkstra against
scipy's, and the ends of a surface on a shape whose ends are known."""
import numpy as np
import pytest
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import dijkstra

from tracker.fit.geodesic import SurfaceEnds, _geodesic


def _reference(P, valid, src, max_jump):
    """The same graph (8 neighbours, 3-D step lengths, cut where the depth jumps) through scipy."""
    h, w = valid.shape
    rows, cols, vals = [], [], []
    for i in range(h):
        for j in range(w):
            if not valid[i, j]:
                continue
            for di in (-1, 0, 1):
                for dj in (-1, 0, 1):
                    a, b = i + di, j + dj
                    if (di or dj) and 0 <= a < h and 0 <= b < w and valid[a, b] \
                            and abs(P[a, b, 2] - P[i, j, 2]) <= max_jump * P[i, j, 2]:
                        rows.append(i * w + j)
                        cols.append(a * w + b)
                        vals.append(np.linalg.norm(P[a, b] - P[i, j]))
    g = coo_matrix((vals, (rows, cols)), shape=(h * w, h * w)).tocsr()
    return dijkstra(g, directed=True, indices=src).reshape(h, w)


def test_geodesic_distances_match_scipy():
    rng = np.random.default_rng(3)
    h, w = 23, 31
    valid = rng.random((h, w)) > 0.25
    z = 1.0 + 0.003 * rng.standard_normal((h, w))
    z[:, 20:] += 0.05  # a depth edge: reached only around it, if at all
    yy, xx = np.mgrid[0:h, 0:w] * 0.002
    P = np.ascontiguousarray(np.stack([xx * z, yy * z, z], axis=2))
    src = int(np.flatnonzero(valid)[0])
    out = np.empty((h, w))
    _geodesic(P, np.ascontiguousarray(valid), src, 0.025, out)
    ref = _reference(P, valid, src, 0.025)
    ref[~valid] = np.inf
    assert np.isfinite(out).sum() > 100 and np.isinf(out[valid]).sum() > 0  # not vacuous: both kinds
    assert np.array_equal(np.isfinite(out), np.isfinite(ref))
    fin = np.isfinite(ref)
    assert np.allclose(out[fin], ref[fin], rtol=0, atol=1e-12)


def _figure():
    """A person's outline at 1 m seen by a camera of 500 px focal length: a torso, a head on a
    neck, one arm raised to the side (its hand's end at the top left), and a square held 5 cm in
    front of the chest (a depth edge all round). Returns the mask, depth and ray grids."""
    H, W, f = 240, 240, 500.0
    v, u = np.mgrid[0:H, 0:W]
    rx, ry = (u - W / 2) / f, (v - H / 2) / f
    d = np.zeros((H, W))
    torso = (abs(u - 120) < 35) & (v > 120) & (v < 230)
    neck = (abs(u - 120) < 8) & (v > 100) & (v <= 120)
    head = (u - 120) ** 2 + (v - 80) ** 2 < 22 ** 2
    shoulder = (u > 60) & (u <= 86) & (v > 120) & (v < 135)
    arm = (u > 60) & (u < 72) & (v > 20) & (v <= 120)
    body = torso | neck | head | shoulder | arm
    d[body] = 1.0
    patch = (abs(u - 130) < 10) & (abs(v - 180) < 10)
    d[patch] = 0.95
    return d > 0, d, rx, ry


@pytest.mark.parametrize("step", [1, 3], ids=["every pixel", "thinned as the segmentation does"])
def test_the_ends_of_a_figure_are_its_limbs_and_not_a_row_along_one(step):
    mask, d, rx, ry = _figure()
    ends = SurfaceEnds(mask, d, rx, ry, max_jump=0.025, count=3, min_distance=0.05, step=step)
    tops = [tuple(e) for e in ends.ends]
    # the raised arm's end first (farthest along the surface from the torso's middle), then the
    # head's top; not a second point along the arm
    assert 20 <= tops[0][0] <= 26 and 60 <= tops[0][1] <= 72, tops
    assert 57 <= tops[1][0] <= 66 and 100 <= tops[1][1] <= 140, tops  # the head's top arc
    # the part near the arm's end, along the surface: the arm's top, not the head beside it
    near = ends.distance(0) <= 0.06
    v, u = np.nonzero(near)
    assert near.sum() > 100 and u.max() < 72 and v.max() < 60
    # a square held in front of the chest is cut off by its depth edge: not reached at all
    assert np.all(np.isinf(ends.distance(0)[(d > 0) & (d < 0.99)]))
    # every other pixel of the figure has a distance, also off the thinned grid's samples (only
    # a few beside the square's edge, whose nearest sample is the square's, are left unreached)
    body = mask & (d > 0.99)
    assert np.mean(np.isinf(ends.distance(0)[body])) < 0.01
    if step == 1:
        assert not np.isinf(ends.distance(0)[body]).any()


def test_a_small_surface_has_no_ends_beyond_the_least_distance():
    mask, d, rx, ry = _figure()
    blob = np.zeros_like(mask)
    blob[100:110, 100:110] = True
    ends = SurfaceEnds(blob, np.where(blob, 1.0, 0.0), rx, ry, max_jump=0.025, count=4, min_distance=0.2)
    assert ends.ends == []

"""apcd.dtw, apcd.frechet, apcd.swept_area (docs/path_metrics.md) against the reference
packages of the field on seeded random paths of different lengths and dimensions:
`similaritymeasures` (dtw, frechet_dist) and `dtaidistance` (dtw_ndim with the Euclidean
inner distance); the swept area against an explicit loop over the quadrilaterals with the
shoelace formula. Every memory layout gives the same value; bad paths are ModelErrors."""

import numpy as np
import pytest
import similaritymeasures
from dtaidistance import dtw_ndim

import apcd


def cases():
    rng = np.random.default_rng(22)
    for k in range(40):
        n, m, p = int(rng.integers(1, 60)), int(rng.integers(1, 60)), 1 + k % 4
        scale = 10.0 ** rng.uniform(-3, 3)
        yield rng.normal(size=(n, p)) * scale, rng.normal(size=(m, p)) * scale


@pytest.mark.parametrize("a,b", list(cases()))
def test_dtw_and_frechet_equal_the_reference_packages(a, b):
    ref_dtw, _ = similaritymeasures.dtw(a, b)
    got = apcd.dtw(a, b)
    assert got == pytest.approx(ref_dtw, rel=1e-12)
    assert got == pytest.approx(dtw_ndim.distance(a, b, inner_dist="euclidean"), rel=1e-12)
    assert apcd.frechet(a, b) == pytest.approx(similaritymeasures.frechet_dist(a, b), rel=1e-12)


def shoelace_loop(a, b):
    total = 0.0
    for t in range(len(a) - 1):
        quad = [a[t], a[t + 1], b[t + 1], b[t]]
        s = 0.0
        for k in range(4):
            (x0, y0), (x1, y1) = quad[k], quad[(k + 1) % 4]
            s += x0 * y1 - x1 * y0
        total += abs(s) / 2
    return total


@pytest.mark.parametrize("length", [1, 2, 5, 100])
def test_swept_area_equals_the_loop_over_quadrilaterals(length):
    rng = np.random.default_rng(length)
    a, b = rng.normal(size=(length, 2)), rng.normal(size=(length, 2))
    assert apcd.swept_area(a, b) == pytest.approx(shoelace_loop(a, b), rel=1e-12, abs=0.0)


def test_a_rectangle_between_two_segments():
    a = np.array([[0.0, 0.0], [2.0, 0.0], [4.0, 0.0]])
    b = a + [0.0, 1.5]
    assert apcd.swept_area(a, b) == 6.0


def test_every_layout_gives_the_same_value():
    rng = np.random.default_rng(5)
    a, b = rng.normal(size=(30, 2)), rng.normal(size=(20, 2))
    ref = apcd.dtw(a, b), apcd.frechet(a, b), apcd.swept_area(a[:20], b)
    for conv in [np.asfortranarray, lambda x: x[::-1][::-1], lambda x: x.tolist(),
                 lambda x: np.ascontiguousarray(x.T).T, lambda x: x.astype(">f8")]:
        assert (apcd.dtw(conv(a), conv(b)), apcd.frechet(conv(a), conv(b)),
                apcd.swept_area(conv(a[:20]), conv(b))) == ref
    # 1-D arrays are paths of scalars.
    assert apcd.dtw(a[:, 0], b[:, 0]) == apcd.dtw(a[:, :1], b[:, :1])


@pytest.mark.parametrize("a,b,words", [
    (np.zeros((0, 2)), np.zeros((3, 2)), "path a: has no points"),
    (np.zeros((3, 2)), np.zeros((3, 3)), "path b at step 0"),
    (np.zeros((3, 2)), np.array([[0.0, 0.0], [np.nan, 0.0]]), "path b at step 1: coordinate 0 is not finite"),
    (np.zeros((3, 2, 1)), np.zeros((3, 2)), "a: expected a path"),
])
def test_bad_paths_are_model_errors(a, b, words):
    with pytest.raises(apcd.ModelError, match=words):
        apcd.dtw(a, b)


def test_swept_area_needs_planar_paths_of_one_length():
    with pytest.raises(apcd.ModelError, match="planar"):
        apcd.swept_area(np.zeros((3, 3)), np.zeros((3, 3)))
    with pytest.raises(apcd.ModelError, match="has 4 points, path a 3"):
        apcd.swept_area(np.zeros((3, 2)), np.zeros((4, 2)))

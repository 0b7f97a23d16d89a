"""The layout of the word in examples/panda/letters.py (docs/nonlinear.md §9.9): each
letter moved onto the line of writing by a rotation (distances and orientation kept), the
letters one after another along y without overlapping, and every held-out start reachable
by the script's inverse kinematics within the Panda's joint limits. (The physics run
itself takes minutes and is not part of the tests.)"""

import sys

import numpy as np
import pytest

from conftest import EXAMPLES, ROOT

DATA = ROOT / "data" / "helloworld"


@pytest.fixture(scope="module")
def letters():
    sys.path.insert(0, str(EXAMPLES / "panda"))
    import letters

    return letters


def signed_areas(xy):
    """The signed areas of the triangles (p_0, p_k, p_2k) along a path: positive for a
    left turn; a rotation keeps them, a mirror flips their sign."""
    a, b, c = xy[:-2:3], xy[1:-1:3], xy[2::3]
    return (b[:, 0] - a[:, 0]) * (c[:, 1] - a[:, 1]) - (b[:, 1] - a[:, 1]) * (c[:, 0] - a[:, 0])


def test_the_word_is_the_letters_turned_and_laid_one_after_another(letters):
    layout = letters.word_layout(DATA, "hello")
    assert [c for c, _ in layout] == list("hello")
    previous_end = -np.inf
    for c, place in layout:
        here = letters.demonstrations(DATA, c)
        there = letters.demonstrations(DATA, c, place)
        # Only x and y change; the plane and the pen axis stay.
        np.testing.assert_array_equal(there[..., 2:], here[..., 2:])
        for d0, d1 in zip(here[..., :2], there[..., :2]):
            dist0 = np.linalg.norm(d0[:, None] - d0[None], axis=-1)
            dist1 = np.linalg.norm(d1[:, None] - d1[None], axis=-1)
            np.testing.assert_allclose(dist1, dist0, atol=1e-12)
            np.testing.assert_allclose(signed_areas(d1), signed_areas(d0), atol=1e-12)
        y = there[..., 1]
        # In order along y, 1 cm apart (the first letter after nothing).
        if np.isfinite(previous_end):
            assert abs(y.min() - previous_end - letters.WORD_GAP) < 1e-12, c
        previous_end = y.max()
    # Centred at y = 0.
    first = letters.demonstrations(DATA, "h", layout[0][1])[..., 1].min()
    assert abs(first + previous_end) < 1e-12


def test_every_start_of_the_word_is_reachable_within_the_joint_limits(letters):
    probe = letters.model(letters.Q_READY)
    lo, hi = probe.joint_limits.T
    for c, place in letters.word_layout(DATA, "hello"):
        demos = letters.demonstrations(DATA, c, place)
        for k in range(len(demos)):
            q, residual = letters.inverse_kinematics(probe, demos[k, 0])
            assert residual < 1e-8, (c, k, residual)
            assert np.all((q >= lo) & (q <= hi)), (c, k, q)

import numpy as np
import pytest
import scipy.linalg
from hypothesis import given
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from companion.control.linalg import expm


# What the core exponentiates: A*dt of 2x2 axis models and the 8x8 augmented polar model.  Entries
# are 0 or at least 1e-9 in size: scipy 1.17's expm itself is wrong on a near-zero diagonal beside a
# nilpotent block ([[4e-190, 1], [0, 0]] gives it -0 where exp says 1; ours gives 1).
ENTRY = st.one_of(st.just(0.0), st.floats(1e-9, 5), st.floats(-5, -1e-9))


@given(st.integers(1, 8).flatmap(lambda n: arrays(np.float64, (n, n), elements=ENTRY)))
def test_matches_scipy(a):
    want = scipy.linalg.expm(a)
    assert np.allclose(expm(a), want, rtol=1e-10, atol=1e-10 * max(1.0, np.max(np.abs(want))))


def test_a_tiny_diagonal_beside_a_nilpotent_block_is_exponentiated_right():
    """The case scipy's expm gets wrong (above): exp([[e, 1], [0, 0]]) = [[1, 1], [0, 1]] to rounding."""
    got = expm(np.array([[3.97e-190, 1.0, 0.0], [0.0, 0.0, 0.0], [0.0, 0.0, 5.0]]))
    assert np.allclose(got, [[1.0, 1.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, np.exp(5.0)]], rtol=1e-12, atol=1e-12)


def test_exact_to_rounding_for_small_norms():
    rng = np.random.default_rng(0)
    for _ in range(200):
        a = rng.normal(size=(5, 5)) * 0.3
        assert np.allclose(expm(a), scipy.linalg.expm(a), rtol=1e-14, atol=1e-15)


def test_known_values():
    assert np.allclose(expm(np.zeros((3, 3))), np.eye(3))
    rot = expm(np.array([[0.0, -np.pi / 2], [np.pi / 2, 0.0]]))
    assert np.allclose(rot, [[0, -1], [1, 0]], atol=1e-14)
    assert expm(np.array([[1.0]]))[0, 0] == pytest.approx(np.e, rel=1e-15)


def test_rejects_bad_input():
    with pytest.raises(ValueError):
        expm(np.ones((2, 3)))
    with pytest.raises(ValueError):
        expm(np.array([[np.nan]]))

"""Tests for gpatlas.gp._blas against the slow twins (scipy solve_triangular, numpy cholesky)."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.linalg import solve_triangular

from gpatlas.gp._blas import potrf_lower, trsm_left_lower


@pytest.fixture
def rng():
    return np.random.default_rng(7)


def spd(rng, n):
    A = rng.normal(size=(n, n))
    return A @ A.T + n * np.eye(n)


def garbage_buffer(rng, cap):
    return np.asfortranarray(rng.normal(size=(cap, cap)) * 1e3)


def factor_buffer(rng, cap, n):
    """A (cap, cap) buffer whose leading n×n lower triangle is a Cholesky factor; the strict
    upper triangle and everything outside the block is garbage that must be ignored."""
    buf = garbage_buffer(rng, cap)
    L = np.linalg.cholesky(spd(rng, n))
    buf[:n, :n][np.tril_indices(n)] = L[np.tril_indices(n)]
    return buf, L


@pytest.mark.parametrize("transpose", [False, True])
@pytest.mark.parametrize(("cap", "n", "m"), [(50, 50, 7), (80, 33, 1), (64, 10, 200)])
def test_trsm_matches_solve_triangular(rng, cap, n, m, transpose):
    buf, L = factor_buffer(rng, cap, n)
    before = buf.copy(order="F")
    B = np.asfortranarray(rng.normal(size=(n, m)))
    expected = solve_triangular(L, B, lower=True, trans="T" if transpose else "N")
    trsm_left_lower(buf, n, B, transpose=transpose)
    np.testing.assert_allclose(B, expected, rtol=1e-10, atol=1e-12)
    np.testing.assert_array_equal(buf, before)  # the factor buffer is read-only


def test_trsm_one_dimensional_rhs(rng):
    buf, L = factor_buffer(rng, 40, 25)
    b = rng.normal(size=25)
    expected = solve_triangular(L, b, lower=True)
    trsm_left_lower(buf, 25, b)
    np.testing.assert_allclose(b, expected, rtol=1e-10)


def test_trsm_empty_is_noop(rng):
    buf, _ = factor_buffer(rng, 10, 5)
    before = buf.copy()
    B = np.asfortranarray(np.zeros((5, 0)))
    trsm_left_lower(buf, 5, B)
    empty = np.asfortranarray(np.zeros((0, 3)))
    trsm_left_lower(buf, 0, empty)
    assert B.shape == (5, 0) and empty.shape == (0, 3)
    np.testing.assert_array_equal(buf, before)  # the factor is untouched
    # the early return for empty work comes after the checks: a mis-shaped empty is refused
    with pytest.raises(TypeError, match="right-hand side"):
        trsm_left_lower(buf, 4, B)


def test_trsm_rejects_bad_arrays(rng):
    buf, _ = factor_buffer(rng, 20, 10)
    with pytest.raises(TypeError, match="factor buffer"):
        trsm_left_lower(np.ascontiguousarray(buf), 10, np.asfortranarray(np.ones((10, 2))))
    with pytest.raises(TypeError, match="factor buffer"):
        trsm_left_lower(buf.astype(np.float32, order="F"), 10, np.ones((10, 1), order="F"))
    with pytest.raises(ValueError, match="exceeds buffer shape"):
        trsm_left_lower(buf, 21, np.ones((21, 1), order="F"))
    with pytest.raises(TypeError, match="right-hand side"):
        trsm_left_lower(buf, 10, np.ones((9, 2), order="F"))
    with pytest.raises(TypeError, match="right-hand side"):
        trsm_left_lower(buf, 10, np.ones((10, 3), order="C"))


@pytest.mark.parametrize(("cap", "start", "n"), [(30, 0, 30), (70, 0, 41), (70, 23, 31)])
def test_potrf_matches_numpy_cholesky_at_offset(rng, cap, start, n):
    A = spd(rng, n)
    buf = garbage_buffer(rng, cap)
    buf[start:start + n, start:start + n] = A
    before = buf.copy(order="F")
    assert potrf_lower(buf, start, n) == 0
    block = buf[start:start + n, start:start + n]
    np.testing.assert_allclose(np.tril(block), np.linalg.cholesky(A), rtol=1e-10, atol=1e-12)
    # The strict upper triangle of the block and everything outside it are untouched.
    iu = np.triu_indices(n, 1)
    np.testing.assert_array_equal(block[iu], before[start:start + n, start:start + n][iu])
    outside = np.ones((cap, cap), dtype=bool)
    outside[start:start + n, start:start + n] = False
    np.testing.assert_array_equal(buf[outside], before[outside])


def test_potrf_then_trsm_solves_system(rng):
    """Factor the leading block, then solve (L Lᵀ) x = A x with the two trsm variants."""
    n, cap = 45, 90
    A = spd(rng, n)
    buf = garbage_buffer(rng, cap)
    buf[:n, :n] = A
    assert potrf_lower(buf, 0, n) == 0
    x = np.asfortranarray(rng.normal(size=(n, 3)))
    rhs = np.asfortranarray(A @ x)
    trsm_left_lower(buf, n, rhs)
    trsm_left_lower(buf, n, rhs, transpose=True)
    np.testing.assert_allclose(rhs, x, rtol=1e-9, atol=1e-10)


def test_potrf_reports_first_failing_minor(rng):
    n, k = 12, 5  # leading 4×4 minor positive definite, 5×5 not
    A = spd(rng, n)
    A[k - 1, k - 1] = -1e3
    buf = garbage_buffer(rng, 20)
    buf[3:3 + n, 3:3 + n] = A
    assert potrf_lower(buf, 3, n) == k
    assert potrf_lower(buf, 3, 0) == 0
    with pytest.raises(ValueError, match="exceeds buffer shape"):
        potrf_lower(buf, 10, 11)

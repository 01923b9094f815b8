"""In-place BLAS/LAPACK calls on the leading block of a larger column-major buffer.

scipy's f2py wrappers copy any array that is not contiguous, so a triangular solve against the
leading n×n block of a (cap, cap) buffer would copy the whole factor on every call (MEASURED.md:
at N = 4000 the copy costs 20× the solve itself). scipy also exports the raw routines for Cython
(``scipy.linalg.cython_blas`` / ``cython_lapack``); we call those through ctypes with the leading
dimension ``lda = cap``, exactly as Fortran code would. ctypes releases the GIL during the call.

The slow, obviously-correct twins are ``scipy.linalg.solve_triangular`` and
``numpy.linalg.cholesky`` on copies; tests compare against them.
"""

from __future__ import annotations

import ctypes

import numpy as np
from scipy.linalg import cython_blas, cython_lapack

__all__ = ["potrf_lower", "trsm_left_lower"]

_c_int_p = ctypes.POINTER(ctypes.c_int)
_c_double_p = ctypes.POINTER(ctypes.c_double)
_c_char_p = ctypes.c_char_p

ctypes.pythonapi.PyCapsule_GetName.restype = ctypes.c_char_p
ctypes.pythonapi.PyCapsule_GetName.argtypes = [ctypes.py_object]
ctypes.pythonapi.PyCapsule_GetPointer.restype = ctypes.c_void_p
ctypes.pythonapi.PyCapsule_GetPointer.argtypes = [ctypes.py_object, ctypes.c_char_p]


def _function(module, name: str, argtypes):
    capsule = module.__pyx_capi__[name]
    pointer = ctypes.pythonapi.PyCapsule_GetPointer(
        capsule, ctypes.pythonapi.PyCapsule_GetName(capsule))
    return ctypes.CFUNCTYPE(None, *argtypes)(pointer)


# void dtrsm(char *side, char *uplo, char *transa, char *diag, int *m, int *n, double *alpha,
#            double *a, int *lda, double *b, int *ldb)
_dtrsm = _function(cython_blas, "dtrsm", [_c_char_p] * 4 + [_c_int_p, _c_int_p, _c_double_p,
                                                              _c_double_p, _c_int_p,
                                                              _c_double_p, _c_int_p])
# void dpotrf(char *uplo, int *n, double *a, int *lda, int *info)
_dpotrf = _function(cython_lapack, "dpotrf", [_c_char_p, _c_int_p, _c_double_p, _c_int_p,
                                               _c_int_p])


def _check_buffer(buf: np.ndarray, n: int) -> None:
    if buf.dtype != np.float64 or not buf.flags.f_contiguous or buf.ndim != 2:
        raise TypeError("factor buffer must be a 2-D Fortran-ordered float64 array")
    if n > min(buf.shape):
        raise ValueError(f"block size {n} exceeds buffer shape {buf.shape}")


def _ptr(a: np.ndarray):
    return a.ctypes.data_as(_c_double_p)


def trsm_left_lower(buf: np.ndarray, n: int, B: np.ndarray, *, transpose: bool = False) -> None:
    """Solve L X = B (or Lᵀ X = B) in place, L = lower triangle of ``buf[:n, :n]``.

    Parameters
    ----------
    buf : (cap, cap) float, Fortran order
        Holds the factor in its leading n×n block; never copied.
    n : int
    B : (n, m) float, Fortran order
        Right-hand sides; overwritten with the solution.
    """
    _check_buffer(buf, n)
    if B.dtype != np.float64 or not B.flags.f_contiguous or B.shape[0] != n:
        raise TypeError("right-hand side must be a Fortran-ordered float64 (n, m) array")
    if n == 0 or B.size == 0:
        return
    m = B.shape[1] if B.ndim == 2 else 1
    _dtrsm(b"L", b"L", b"T" if transpose else b"N", b"N",
           ctypes.byref(ctypes.c_int(n)), ctypes.byref(ctypes.c_int(m)),
           ctypes.byref(ctypes.c_double(1.0)), _ptr(buf),
           ctypes.byref(ctypes.c_int(buf.shape[0])), _ptr(B),
           ctypes.byref(ctypes.c_int(n)))


def potrf_lower(buf: np.ndarray, start: int, n: int) -> int:
    """Cholesky-factorise ``buf[start:start+n, start:start+n]`` in place (lower triangle).

    Returns LAPACK's ``info``: 0 on success, k > 0 if the leading k×k minor is not positive
    definite. The strictly upper triangle of the block is left untouched.
    """
    _check_buffer(buf, start + n)
    if n == 0:
        return 0
    info = ctypes.c_int(0)
    offset = buf[start:, start:]  # a view: same memory, pointer moved to (start, start)
    address = ctypes.cast(offset.ctypes.data, _c_double_p)
    _dpotrf(b"L", ctypes.byref(ctypes.c_int(n)), address,
            ctypes.byref(ctypes.c_int(buf.shape[0])), ctypes.byref(info))
    return int(info.value)

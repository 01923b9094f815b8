"""Test-session set-up shared by every test module."""

from threadpoolctl import threadpool_limits

# One BLAS thread, as the command line uses (see gpatlas.cli.main): the tests' matrices are
# small, and with two threads on a loaded 2-core machine OpenBLAS spends its time spinning.
threadpool_limits(limits=1, user_api="blas")

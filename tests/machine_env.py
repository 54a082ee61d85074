"""The environment a test's bare child process keeps from this machine."""

import os

NUMERICS_ENV = ("OPENBLAS_", "GOTOBLAS_", "OMP_", "MKL_", "NPY_")
"""Prefixes of the variables that configure the machine's numerical libraries."""


def numerics_env() -> dict:
    """This machine's numerical-library settings, for a child started with a bare environment.

    They are the machine's, not the checkout's: OpenBLAS picks its kernels by
    ``OPENBLAS_CORETYPE`` (where a machine pins it), and another kernel moves the last bits of
    a result, so a child without them does not compute what this process computes.
    """
    return {k: v for k, v in os.environ.items() if k.startswith(NUMERICS_ENV)}

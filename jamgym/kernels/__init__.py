"""Numba kernels: small ``@njit(cache=True)`` functions over flat float64 arrays."""

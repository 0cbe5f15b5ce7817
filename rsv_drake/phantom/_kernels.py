"""Numba kernels of the phantom package (imported on first use: numba takes a while to load)."""

from __future__ import annotations

from numba import njit

BLOCK = 32


@njit(cache=True, nogil=True)
def reverse_axes_into(src, dst):
    """``dst[i, j, k] = src[k, j, i]``, copied in cubic blocks so both arrays stay in cache."""
    n0, n1, n2 = src.shape
    for a0 in range(0, n0, BLOCK):
        for a1 in range(0, n1, BLOCK):
            for a2 in range(0, n2, BLOCK):
                for k in range(a0, min(a0 + BLOCK, n0)):
                    for j in range(a1, min(a1 + BLOCK, n1)):
                        for i in range(a2, min(a2 + BLOCK, n2)):
                            dst[i, j, k] = src[k, j, i]

"""Compiled shapes: a size rounded up to a power of two, so that calls of many sizes share a few compiled XLA
programs (each size of an eagerly or jit-called function is a program of its own)."""

from __future__ import annotations


def size_class(n: int, *, least: int, up_to: int | None = None) -> int:
    """The power of two at or above ``n`` (at least ``least``); ``n`` itself above ``up_to``, where given."""
    if up_to is not None and n > up_to:
        return n
    return max(least, 1 << max(0, n - 1).bit_length())

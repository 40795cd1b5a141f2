"""Compiled-kernel helpers.

The numba decorator and its source-hashed cache (``jit``), and straight-line
``exp``/``log``/``expm1`` that vectorise (``vmath``).
"""

"""A training run in one process.

The trainer and its batches (``runner``), the run directory and its MCAP episodes
(``runlog``) and the memory estimate (``memory``).
"""

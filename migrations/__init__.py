"""Alembic migrations of the library catalog (hand-written: DuckDB cannot be reflected).

Run them through :mod:`store.library._migrate` (``motionlib db upgrade``); the scripts are found
next to this file, so they work from an installed package as well as from a checkout.
"""

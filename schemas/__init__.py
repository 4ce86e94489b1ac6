"""Dexlab's wire contract: pydantic models of every message and every key expression.

Imports only pydantic and numpy; every other package speaks through it (docs/architecture.md).
"""

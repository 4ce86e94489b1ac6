"""The primitive store: SQLite tables of learned primitives and their method-specific lookups."""

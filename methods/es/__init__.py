"""Fuentes & Nelson's ES method: the quality f, the optimisers and the table's lookup."""

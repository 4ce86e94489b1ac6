"""Reproductions of the three papers in simulation: `dexlab reproduce fuentes|solak|novelty`."""

"""The novelty method's pure parts (paper 002): Kohonen map, novelty rules, sequencer."""

"""Shape identity (eq. 1 of the novelty paper and the outline signature), shared by the novelty
executor and the store's `shape_match` lookup: a package of its own because it needs OpenCV,
which the wire contract (`schemas`) does not import, and neither side may import the other."""

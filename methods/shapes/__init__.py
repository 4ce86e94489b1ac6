"""Shape identity (eq. 1 of the novelty paper and the outline signature) and a stored shape's
primitive keys, shared by the novelty executor, the novelty learner and the store's
`shape_match` lookup; it needs OpenCV, which the wire contract (`schemas`) does not import."""

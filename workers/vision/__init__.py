"""Camera vision for the novelty method: contours, polygons, poses, LEDs and the shape memory."""

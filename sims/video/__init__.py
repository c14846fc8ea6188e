"""Camera twins: the scene's appearance, the lens-and-sensor image, the video signal."""

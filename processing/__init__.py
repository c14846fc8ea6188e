"""Processing: pure algorithms on measurements, and workers that run them on the bus."""

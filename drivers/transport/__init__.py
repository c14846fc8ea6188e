"""Transports: move bytes or frames, know no protocol."""

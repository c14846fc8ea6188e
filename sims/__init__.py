"""Simulated world and device twins."""

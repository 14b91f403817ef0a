"""Simulated capture sets: the only part of calib/ that may import sim."""

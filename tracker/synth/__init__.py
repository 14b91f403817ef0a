"""Rendered training and validation data: the only part of tracker/ that may import sim."""

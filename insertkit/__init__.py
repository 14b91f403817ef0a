"""insertkit: staged robotic connector insertion on a randomized industrial task board."""

__version__ = "0.1.0"

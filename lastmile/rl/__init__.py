"""insertkit.lastmile.rl: the RL core (SAC, critic ensemble, networks, replay, samplers, BC); no simulator."""

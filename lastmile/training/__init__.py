"""insertkit.lastmile.training: the training harness (rollouts, prior, warm start, DAgger, interventions, rewards, demos, the trainer)."""

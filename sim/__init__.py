"""insertkit.sim"""

"""insertkit.tracker"""

"""insertkit.geometry_ctrl"""

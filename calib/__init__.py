"""insertkit.calib"""

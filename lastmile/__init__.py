"""insertkit.lastmile"""

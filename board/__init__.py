"""insertkit.board"""

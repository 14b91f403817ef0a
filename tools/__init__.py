"""insertkit.tools"""

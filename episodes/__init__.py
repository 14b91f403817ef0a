"""insertkit.episodes"""

"""Data, not code: the packaged validation-set definitions and trial configs (index.json names them).

A package only so that a wheel carries the files and `importlib.resources` finds them; see
`insertkit.resources` and `insertkit datasets`.
"""

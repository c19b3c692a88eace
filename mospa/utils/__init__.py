"""Small shared helpers at the bottom of the house (tier 0): progress bars, atomic file writes,
the user-facing errors of the commands (``errors``), and the old import paths of moved modules
(``moved``). Imports nothing of mospa.
"""

"""Small shared helpers (progress bars, atomic file writes)."""

"""mospa: spatial-audio-driven human motion generation."""

"""Plant simulator node."""

"""DSC backstepping controller node."""

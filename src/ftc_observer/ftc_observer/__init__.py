"""Non-fragile NN observer node."""

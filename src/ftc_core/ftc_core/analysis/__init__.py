"""Offline analysis of recorded or simulated runs: threshold tuning, figures, the paper report."""

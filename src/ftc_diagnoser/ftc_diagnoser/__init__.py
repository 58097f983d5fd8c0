"""Fault diagnoser node."""

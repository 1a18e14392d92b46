"""Arm models, drivers, cameras and the simulated lab cell."""

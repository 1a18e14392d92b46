"""Simulated lab cell: arm, gripper, scene, renderer, water, cameras."""

"""Eye-in-hand viewpoint, trajectories, approach-and-grasp, and the Δθ measure."""

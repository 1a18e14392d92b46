"""Detection and pose estimation of cylinders: mono ROI and pose, stereo, cylinder fitting."""

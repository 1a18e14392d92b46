"""Camera, stereo and hand-eye calibration; stereo-to-base registration."""

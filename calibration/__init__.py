"""The calibration wizard: stage-to-image maps per camera, rotation axes, drift checks."""

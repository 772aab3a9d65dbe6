"""Vision: camera model and calibration file, cylinder extraction per view, 3-D reconstruction."""

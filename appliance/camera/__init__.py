"""Frames in: sources (files, V4L2, MJPEG/OSC, the synthetic scene), camera profiles, stitching, calibration, USB discovery."""

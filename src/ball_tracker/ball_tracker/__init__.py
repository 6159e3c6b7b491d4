"""Stereo-camera ball tracker: colour detection, triangulation, ballistic fit, plane crossing."""

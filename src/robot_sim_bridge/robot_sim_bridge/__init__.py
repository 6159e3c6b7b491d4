"""Simulated CB-i upper body in MuJoCo: 500 Hz joint PD controller, PS Move, stereo cameras."""

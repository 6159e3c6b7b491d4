"""Simulated CB-i upper body in MuJoCo with its 500 Hz joint PD controller, PS Move and stereo cameras."""

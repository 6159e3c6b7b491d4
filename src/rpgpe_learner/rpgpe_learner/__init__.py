"""Recursive importance-weighted PGPE learner (R-IW-PGPE), its policies, runner and learner node."""

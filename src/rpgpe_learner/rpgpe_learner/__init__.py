"""Recursive importance-weighted PGPE (R-IW-PGPE) and its peers, learning on the simulated
CB-i in-process or over ROS; docs/architecture.md maps the subpackages."""

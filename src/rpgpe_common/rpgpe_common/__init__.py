"""What the project's ROS nodes share (:mod:`rpgpe_common.node`); no node logic."""

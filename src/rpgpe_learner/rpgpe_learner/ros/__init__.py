"""The ROS 2 side: learner_node and its trial backends over topics, the supervisor that
starts the nodes (bringup, launch files, domains), the e-stop client and the bag player."""

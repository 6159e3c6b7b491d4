"""The learning algorithms: R-IW-PGPE and its estimators, REINFORCE, the policies, the tasks'
episode logic and returns, and the learner adapters the run loop drives. No ROS, no files."""

# Defaults of the simulated CB-i (robot_sim_bridge.sim.CBiSim / CBiSimBatch keyword arguments).
# ROS params-file format; the in-process runner reads the same file (sim.load_params()).
# Gains and limits are explained in docs/robot_model.md.
sim_node:
  ros__parameters:
    # "cartpole" (PS Move in the left hand) or "basketball" (ball in the cupped right hand,
    # goal, stereo cameras)
    scene: cartpole
    # MJCF file; empty = the scene's default (models/cbi_cartpole.xml, models/cbi_basketball.xml)
    model_file: ""
    # Table 2 PD gains in JOINT_NAMES order: torso_yaw, l_shoulder_pitch, l_shoulder_roll,
    # l_shoulder_yaw, l_elbow, l_wrist_yaw, l_wrist_pitch, l_wrist_roll, then the r_ joints.
    kp: [2000.0, 600.0, 600.0, 200.0, 300.0, 30.0, 40.0, 40.0, 600.0, 600.0, 200.0, 300.0, 30.0, 40.0, 40.0]
    kd: [120.0, 30.0, 30.0, 8.0, 12.0, 1.0, 1.2, 1.2, 30.0, 30.0, 8.0, 12.0, 1.0, 1.2, 1.2]
    # seconds the home posture is held once at start-up (arm sags, ball settles); reset
    # restores that state
    settle_time: 1.0
    # stereo pair (basketball scene)
    camera_width: 320
    camera_height: 240
    camera_rate_hz: 60.0

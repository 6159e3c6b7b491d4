# Hardware profile: `rpgpe learn --transport ros` with profile "hardware"
# (ros_transport.learn_over_ros(..., profile="hardware")).
#
# sim_node is NOT started. ros_transport starts only bridge_node (cart-pole) or tracker_node
# (basketball) and learner_node, with the parameters below, on the run's ROS_DOMAIN_ID; the
# drivers of the real robot, the PS Move and the stereo camera must already run on that
# domain and speak exactly the topics listed under `drivers` (standard interfaces only).
#
# Time: every node uses the wall clock (use_sim_time false, nobody publishes /clock); all
# stamps are wall-clock stamps of the drivers. Real-time mode: no lockstep; the drivers run
# at their own rates, the learner takes one policy step per cartpole/joint_states message
# (one 2 ms cart-pole step, driven by each PS Move Imu) with the newest joint_states, and
# stamps its one-point commands with the wall clock. A basketball shot is one trajectory
# (time_from_start i * 2 ms) that the robot driver executes by its own clock.
#
# Watchdog: a trial with no awaited message for learner_node's ros.step_timeout seconds
# (the cart-pole steps at 500 Hz, so 0.5 s is 250 missed steps), or with a change of any
# drop counter (cartpole/dropped, ball/dropped), is invalid and not used by the learner.
# Homing: before every trial the learner brings the robot to its home posture with one
# one-point trajectory (every joint, time_from_start = the largest joint distance divided by
# ros.home_speed), holds it ros.home_settle s and checks it within ros.home_tolerance (else
# the trial is invalid and run again): the driver executes it as any trajectory, so homing
# needs nothing of it beyond the contract (docs/hardware.md). With 0.5 rad/s a trial that
# ended 1 rad from home takes 2 s + 0.5 s to home.
hardware:
  learner_node:
    ros.mode: realtime          # lockstep | realtime
    ros.reset_sim: false        # no sim/reset service: only cartpole/reset, ball/reset
    ros.step_timeout: 0.5       # s without an awaited message -> trial invalid
    ros.sensor_reliability: best_effort  # record psmove/imu and the stereo images from a
                                # sensor-data (best-effort) driver too
    ros.home_speed: 0.5         # rad/s: the homing trajectory's fastest joint (0: no homing)
    ros.home_settle: 0.5        # s held at home before the trial starts
    ros.home_tolerance: 0.05    # rad from home still accepted after homing
    ros.heartbeat_lease: 1.0    # s without a device node's heartbeat -> reported hung, run
                                # stopped (>= 1: the nodes offer 1 s); raise it for a node
                                # that pauses longer (a 1.5 s pause ends the run at 1.0)
    use_sim_time: false
  bridge_node:
    use_sim_time: false
    ros.qos_depth: 10           # the PS Move driver is not lockstepped: keep a few
    ros.imu_reliability: best_effort  # matches a sensor-data (best-effort) driver and a
                                # reliable one alike
  tracker_node:
    use_sim_time: false
    ros.image_reliability: best_effort  # likewise for the stereo driver
  drivers:
    robot_driver:               # the CB-i's joint-level controller (PD at 500 Hz)
      publishes:
        /joint_states: sensor_msgs/msg/JointState   # 500 Hz; 15 joints (docs/CONVENTIONS.md),
                                                    # position, velocity, effort
        /sim/estopped: std_msgs/msg/Bool            # latched: the e-stop state
      subscribes:
        /joint_commands: trajectory_msgs/msg/JointTrajectory  # one point due now: the
                                                    # set-point; several, or one due later:
                                                    # execute at time_from_start
        /estop: std_msgs/msg/Bool                   # true engages the e-stop (any QoS)
      services:
        /sim/estop: std_srvs/srv/SetBool            # true engages, false releases
      # What the driver must enforce where commands enter the robot, as sim_node does in
      # simulation (the values are sim_node's defaults; tests/test_hardware_profile.py
      # keeps them equal): refuse (never clamp silently, log naming the limit) a position
      # outside a joint's range (docs/robot_model.md) or a commanded or implied joint speed
      # above max_velocity; saturate torques at each actuator's limit; hold the present
      # posture with zero velocity when no new command came for command_timeout seconds
      # after the last set-point (joint_trajectory_controller's cmd_timeout); after a
      # trajectory's end hold its final point as the set-point (not the posture reached).
      # E-stop: on /estop (std_msgs/Bool) true hold and refuse every command until a
      # /sim/estop false call (/estop false releases nothing), and publish the state latched
      # on /sim/estopped, which the learner pauses on. Subscribe to /estop so that every
      # publisher matches (latched reliable, and volatile best effort: a transient-local
      # subscription alone misses default-QoS publishers). tools/standin_driver.py does all
      # of it through rpgpe_common.trajectory, the code sim_node uses;
      # tests/test_conformance.py checks a driver against the contract (docs/hardware.md).
      limits:
        max_velocity: 20.0          # rad/s (the learner's own policy clips at 4 and 12)
        command_timeout: 0.2        # s
    psmove_driver:              # PS Move controller in the robot's left hand
      publishes:
        /psmove/imu: sensor_msgs/msg/Imu            # gyro in angular_velocity (rad/s, frame
                                                    # psmove), >= 500 Hz, increasing stamps;
                                                    # QoS reliable or best effort (sensor data)
    stereo_driver:              # basketball only: the rectified stereo pair
      publishes:
        /stereo/left/image_raw: sensor_msgs/msg/Image        # rgb8; images and camera_info
                                                             # reliable or best effort
        /stereo/right/image_raw: sensor_msgs/msg/Image
        /stereo/left/camera_info: sensor_msgs/msg/CameraInfo
        /stereo/right/camera_info: sensor_msgs/msg/CameraInfo
        /stereo/left/pose: geometry_msgs/msg/PoseStamped     # latched, left optical frame
                                                             # in the world (calibration)

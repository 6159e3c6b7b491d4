# Defaults of the learner, shared by `rpgpe learn` (in-process) and learner_node (ROS).
# Task sections hold the paper's constants and hyperparameters; see tasks.py for each key.
learner_node:
  ros__parameters:
    task: cartpole            # cartpole | basketball
    method: riwpgpe           # reinforce | pgpe | iwpgpe | riwpgpe | cmaes | model
    iterations: 100
    seed: 0
    record: true              # write one rosbag2 (MCAP) bag per episode
    cartpole:
      duration: 2.0           # s, length of one trial
      dt: 0.002               # s, control period (500 Hz)
      alpha: 0.5              # eq. 9
      beta: 0.0005            # eq. 10
      gamma: 0.999            # discount per step
      trials: 10              # N
      reuse: 100              # L
      recursions: 100         # S
      learning_rate: 0.2      # epsilon per application of H (the paper: 0.05; tuned, see
                              # docs/results.md; rpgpe reproduce uses 0.05 with variant paper)
      initial_std: 0.5
      variant: mis            # estimator: mis (default) | paper (eq. 4-7 as written)
      max_std_shift: 1.03     # mis: sigma changes by at most this factor per iteration
      max_weight: 1.0         # mis: no sample weighs more than an on-policy one
      hold_kl: 0.5            # mis: after a successful mean policy, the next tell moves the
                              # mean by at most this many nats (issue 25, docs/investigations/
                              # stay.md; .inf: off, as every experiment before it ran)
      evaluate_every: 1       # run the mean policy every k iterations (0: never)
      max_joint_velocity: 4.0
      success_angle: 0.3
      success_window: 0.5
      # method model only (learning/model.py: the arm learned from the recorded episodes,
      # the policy searched in virtual trials; docs/investigations/model.md)
      model_members: 1        # models in the ensemble (1: no uncertainty; 1 and the margin
                              # chosen by rpgpe reproduce model_choice)
      model_population: 16    # virtual candidates per generation of the search
      model_generations: 30   # generations of the search per iteration
      model_history: 0        # learn from the last this many iterations (0: all)
      model_ridge: 1.0e-6     # ridge penalty per row of standardised features
      model_margin: 0.15      # the search's objective: the return, less model_margin_weight
      model_margin_weight: 1000.0  # per rad of the pole's worst angle of the success window
                              # beyond model_margin rad (0: the return alone)
      model_starts: 8         # virtual trials per candidate from perturbed starts, drawn each
                              # generation within (0: the nominal start alone; 8 chosen by
                              # rpgpe reproduce model_more_starts):
      model_start_pole_angle: 0.1     # rad, the pole's angle from hanging at rest
      model_start_pole_velocity: 0.2  # rad/s, its angular velocity
      model_start_arm: 0.02           # rad, each arm joint from home
    basketball:
      duration: 0.5
      dt: 0.002
      n_basis: 10
      alpha0: 100.0           # eq. 11
      alpha1: 5.0             # eq. 11
      beta: 0.0005            # eq. 12
      gamma: 0.999
      goal_y: 2.0
      plane_height: 1.0       # text says 1 m; Fig. 9 caption says 0.5 m
      ring_radius: 0.23
      flight_timeout: 2.5
      trials: 10              # N
      reuse: 10               # L
      recursions: 10          # S
      learning_rate: 0.2      # the paper: 0.05 (see cartpole)
      initial_std: 2.0        # rad/s per basis weight: wide enough that throws of different
                              # lengths occur from the start (0.5 barely moves the ball)
      variant: mis
      max_std_shift: 1.1
      max_weight: 1.0
      evaluate_every: 1
      max_joint_velocity: 12.0

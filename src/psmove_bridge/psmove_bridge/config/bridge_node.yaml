# Virtual cart-pole driven by the PS Move pitch rate (psmove_bridge/cartpole.py).
# Keys are the keyword names of CartPoleParams; docs/cartpole.md gives the reasons.
bridge_node:
  ros__parameters:
    cart_mass: 1.0            # kg
    pole_mass: 0.1            # kg, uniform rod
    pole_length: 1.0          # m, full rod length (centre of mass at 0.5 m)
    gravity: 9.81             # m/s^2
    cart_friction: 0.1        # N s/m, viscous
    pole_friction: 0.002      # N m s/rad, viscous hinge
    track_half_length: 6.0    # m, hard inelastic stops at +-6 m
    dt: 0.002                 # s, control period (one RK4 step)
    force_limit: 20.0         # N, saturation of the cart force
    gyro_gain: 4.0            # N s/rad: F = gyro_gain * omega_pitch (saturates at 5 rad/s)
    gyro_axis: 1              # PS Move gyro component that is the pitch rate (0=x, 1=y, 2=z)

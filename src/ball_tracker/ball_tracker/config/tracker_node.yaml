# Stereo ball tracker (ball_tracker/stereo.py). Keys are BallTracker's keyword names.
# The projection matrices come from the CameraInfo topics, T_world_left from calibration.
tracker_node:
  ros__parameters:
    hsv_low: [5, 100, 5]        # OpenCV HSV (H 0-180): orange; low V floor (see detect_ball)
    hsv_high: [25, 255, 255]
    min_area: 20                # px; the 0.11 m ball at 3 m covers ~400 px at 320x240
    encoding: rgb8              # or bgr8
    plane_height: 1.0           # m, crossing plane of eq. 11
    min_points: 6               # triangulated points before a fit is attempted
    outlier_threshold: 0.03     # m, floor of the residual threshold of the one rejection round
    outlier_sigma: 4.0          # robust standard deviations of the residuals
    max_epipolar_error: 2.0     # px, |v_left - v_right| for a rectified pair
    points_below: 3             # observations below the plane that end a throw
    refine: true                # Gauss-Newton refinement of the DLT triangulation
    gravity: [0.0, 0.0, -9.81]  # m/s^2, world frame
    flight_tolerance: 0.03      # m, off the fitted path: still in the hand (ballistic_start)

# Parameters of the controller node (sdtrack ros controller SCENARIO.toml --ros-args
# --params-file examples/ros_params.yaml); each overrides the scenario's value and is
# checked as the scenario's field would be. docs/ros2.md has the table.
sdtrack_controller:
  ros__parameters:
    controller:
      k1: 14.0          # gains (> 0); a change at run time keeps the law's state
      k2: 100.0
    limits:
      u1: .inf          # |u1| <= u1 (m/s^2), .inf: none
      u2: .inf          # |u2| <= u2 (rad/s)
    stale_age: 0.09     # odometry older than this (s) stops the robot: 3 T
    lost_after: 0.1     # sim time: wall seconds before a step's missing sample is lost
    publish_accel: true # the raw inputs on cmd_accel too

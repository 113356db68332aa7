# Overlay for real-time runs (the launch file's mode:=realtime; also the defaults of suite.yaml):
#   --ros-args --params-file config/params/suite.yaml --params-file config/params/realtime.yaml
# The plant is paced to the wall clock and stamps with ROS time (time_base auto -> ros): every node
# keeps the system clock and no clock is published. One time base, never mixed.
/**:
  ros__parameters:
    use_sim_time: false

/**/plant:
  ros__parameters:
    real_time_factor: 1.0
    lock_step: false

# Overlay for as-fast-as-possible runs without waiting for the controller (open-loop studies; the
# launch file's mode:=fast): load after suite.yaml
#   --ros-args --params-file config/params/suite.yaml --params-file config/params/fast.yaml
# The plant stamps with its simulation time and publishes the clock; the other nodes follow it
# (with two suites remap /clock per suite: -r /clock:=/wing2/clock; the launch file does).
# Closed loop, the controller's answers then act whenever they arrive: use lockstep.yaml for that.
/**:
  ros__parameters:
    use_sim_time: true

/**/plant:
  ros__parameters:
    use_sim_time: false       # the plant owns simulation time
    lock_step: false
    real_time_factor: 0.0

# Overlay for deterministic, as-fast-as-possible closed-loop runs (the launch file's mode:=lockstep):
# load after suite.yaml
#   --ros-args --params-file config/params/suite.yaml --params-file config/params/lockstep.yaml
# The plant waits for the controller's answer to every state, stamps with its simulation time and
# publishes the clock; the other nodes follow it (with two suites remap /clock per suite:
# -r /clock:=/wing2/clock; the launch file does).
/**:
  ros__parameters:
    use_sim_time: true

/**/plant:
  ros__parameters:
    use_sim_time: false       # the plant owns simulation time
    lock_step: true
    real_time_factor: 0.0
    delay_samples: 0          # each answer acts over the period of its own state (no delay: the plant waits)

# In lock-step the plant holds each command exactly over the state period (ZOH, no delay): the
# loop the controller's discrete-time design assumes. sample_time must stay 1/publish_rate of
# the plant (suite.yaml: 0.0005 s for 2000 Hz); change both together.
/**/controller:
  ros__parameters:
    sample_time: 0.0005       # [s] = 1 / plant publish_rate
    delay_samples: 0          # no loop delay in lock-step: q = 3e7 gives the sampled-loop boundary 1229.5
    q: 30000000.0

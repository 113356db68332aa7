# ROS 2 parameters of the panel_flutter_ros suite (SI units; lambda is non-dimensional).
#
#   ros2 run panel_flutter_ros plant --ros-args --params-file config/params/suite.yaml
#   ros2 launch panel_flutter_ros flutter_suite.launch.py params_file:=<this file>
#
# Keys '/**/<node>' match that node in any namespace (/panel/plant, /wing2/plant...), so the
# same file serves a second panel started with '-r __ns:=/wing2'. '/**' applies to every node.
# Doubles need a decimal point (300.0, not 300): ROS parameters are typed.
# `ros2 param describe /panel/plant <name>` prints each parameter's meaning, unit and range.
# Protections marked (read-only) are fixed at start: set them here, a peer cannot change them at run
# time (docs/safety.md).

/**:
  ros__parameters:
    panel: ss_square          # panel YAML path or embedded name (ss_square, swept_cantilever)
    mesh: ""                  # '' = mesh of the panel file, or 'NXxNY' such as '6x6'
    structural_damping: -1.0  # modal damping ratio zeta_s; negative: from the panel file

/**/plant:
  ros__parameters:
    lambda: 250.0             # dynamic-pressure parameter (about half the open-loop boundary 545)
    lambda_rate: 0.0          # ramp [1/s of sim time]; 0 = steady
    lambda_max: 1000.0        # (read-only) the ramp stops here; a larger lambda is rejected
    lambda_tolerance: 0.5     # lambda grid of the discretization during a ramp
    mach: 2.0
    speed_of_sound: 295.07    # [m/s], 11 km altitude
    dt: 0.0001                # (read-only) internal step [s] (exact zero-order-hold discretization)
    publish_rate: 2000.0      # (read-only) state rate [Hz]
    pressure_rate: 100.0      # dynamic_pressure rate [Hz]
    publish_clock: true       # /clock while the stamps are simulation time (not in real time: time_base)
    clock_rate: 100.0         # [Hz]
    real_time_factor: 1.0     # 1 = wall clock (stamps: ROS time); 0 = as fast as possible (sim time:
                              # use_sim_time:=true elsewhere; lockstep.yaml, fast.yaml)
    turbulence_intensity: 5.0 # RMS pressure [Pa] of the band-limited turbulence (0 = off)
    turbulence_seed: 0
    turbulence_modes: 4       # forced in-vacuo modes
    turbulence_cutoff: 400.0  # low-pass [Hz], below the 1 kHz Nyquist frequency of the state rate
    lock_step: false          # true: wait for the controller's answer to every state (deterministic)
    time_base: auto           # stamps: auto = ros in real time without lock-step, else sim (read-only)
    frame_id: ""              # header.frame_id of state/dynamic_pressure; '' = the namespace (panel)
    lock_step_timeout: 0.5    # [s] wall: re-publish an unanswered state
    controller_period_samples: 1  # (read-only) the controller acts on every N-th state; must match the controller
    delay_samples: 1          # (read-only) a command acts 1 controller period after its state (the design
                              # compensates it); must match the controller. 1 period = 0.5 ms: plant and
                              # controller in one process (the launch default); docs/control_study.md section 11
    command_timeout: 0.05     # (read-only) [s] sim: older command (by receive time) -> 0 V
    divergence_limit: 0.01    # (read-only) [m] max |w| before the simulation holds (ERROR)
    actuators: all            # (read-only) all | end | interior | '1,2,13' | '1-4 13-16' (must match the controller)
    command_source: controller  # (read-only) node(s) whose piezo_command is applied; others are reported
    impulse_magnitude: 0.01   # [N s] point impulse of ~/impulse
    impulse_x: 0.25           # impulse point, fraction of the length along the flow
    impulse_y: 0.25           # fraction of the width

/**/controller:
  ros__parameters:
    enabled: true
    q: 3000000.0              # LQR state weight (modal units)
    r: 1.0                    # LQR input weight [1/V^2]
    lambda_design: 410.0      # design point (0.8 x coalescence boundary 509)
    modes: 8                  # retained in-vacuo modes (up to 1226 Hz; the discrete design handles aliasing)
    sample_time: 0.0005       # [s] the plant's state period 1/publish_rate (discrete-time ZOH design)
    controller_period_samples: 1
    delay_samples: 1          # loop delay the design compensates: delayed-loop boundary 994.4 (+82 % over 545.45)
    weighting: identity       # identity | energy
    actuators: all            # (read-only) must match the plant
    v_max: 200.0              # (read-only) saturation [V]
    state_timeout: 0.05       # (read-only) [s] wall: no state -> 0 V
    max_displacement: 0.1     # (read-only) [m] states beyond this scale are rejected (model/bounds.py)
    state_source: plant       # (read-only) node(s) whose state is used
    predict_boundary: true    # compute the closed-loop boundary of each design (background)

/**/monitor:
  ros__parameters:
    metric: mass              # mass | euclidean | translation
    angle_source: model       # estimator published on monitor/angle (both go to angle_model / angle_data)
    # warning_source, thresholds, model/data enabled and update rates, lambda_max, max_displacement and
    # stale_timeout are read-only: they make the warning
    warning_source: both      # monitor/warning = the worse of the estimators' levels
    warn_angle: 30.0          # [deg] WARN below (reached at ~74 % of the open-loop boundary)
    error_angle: 12.0         # [deg] ERROR below (~90 %)
    angle_hysteresis: 3.0     # [deg] a level clears this far above its threshold
    error_damping: -0.01      # ERROR while a mode's damping ratio is below this (growing mode)
    warn_margin: 0.25         # model estimator: WARN below this margin to the predicted boundary
    error_margin: 0.10        # model estimator: ERROR below this margin
    lambda_max: 1000.0        # flight conditions above the plant's lambda_max are rejected as faults
    stale_timeout: 1.0        # [s] no state (or processing that far behind) -> STALE
    follow_controller: true   # closed-loop model while controller/design reports an active gain
    model:
      update_rate: 20.0       # [Hz of sim time]
    data:
      window: 1.0             # [s] sliding window of the data estimator
      rank: 12                # DMD truncation rank
      lag: 2                  # instrumental-variable lag [samples]
      max_damping: 0.45       # keep oscillatory modes with damping ratio below this
      min_damping: -0.05      # drop modes growing faster than this (fitting artefacts)
      update_rate: 10.0       # identifications per second of sim time

/**/recorder:
  ros__parameters:
    output_dir: bags
    history: keep_all         # lost fewest states under CPU load (bench/recording_qos.py)

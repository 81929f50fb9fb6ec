# ROS 2 parameters of the three dynmanip nodes (DESIGN section 8), in the standard parameter
# file layout: `ros2 launch dynmanip dynmanip.launch.py` passes this file to the nodes, and the
# Python bring-up (`dynmanip bringup`, the tests) reads the same file.  Each node also reads
# its own section as its declared defaults, so `ros2 run dynmanip <node>` with no file behaves
# the same.  dynmanip_ros/params.py holds each parameter's description and range; a key not
# in its table is refused.  Floats are written as floats (a float parameter refuses an int).
#
# The drive gains and the streaming figures are assumptions of this simulation, chosen for the
# default arm of config/arm.yaml (J_total = 0.748 kg m^2, torque-loop lag 1 ms).

planner:
  ros__parameters:
    config_dir: ""  # empty = the package's config folder
    joint_name: arm_joint
    frame_id: world
    diagnostics_period: 1.0  # s
    trajectory_rate: 500.0  # Hz: the executor's setpoint rate (executor.rate)
    plan_dir: ""  # save every successful plan as <plan_dir>/<task>.json; empty = don't
    plan_process: true  # plan in a worker process: the other nodes' loops keep the GIL
    # processes solving a plan's starts; 1 leaves the second core to the driver and the
    # executor (2 plans about 1.8x faster on 2 cores: bench/RESULTS.md; the plan is the same)
    plan_workers: 1

executor:
  ros__parameters:
    config_dir: ""
    joint_name: arm_joint
    frame_id: world
    diagnostics_period: 0.5  # s
    rate: 500.0  # Hz: one setpoint every 2 ms
    lookahead: 0.1  # s: setpoints leave this far ahead of their time (rides out timer stalls)
    publish_period: 0.005  # s: streaming timer (its jitter is harmless below the lookahead)
    start_delay: 0.15  # s: a run starts this long after /executor/execute (> lookahead)
    handover_delay: 0.02  # s: an abort / pre-emption takes over this long after the request
    start_tolerance_theta: 0.005  # rad: plan start vs measured arm angle
    start_tolerance_dtheta: 0.02  # rad/s: plan start vs measured arm speed
    limit_tolerance: 0.02  # relative slack on speed and torque limits in the plan check
    tracking_error_limit: 0.05  # rad: abort with a safe stop beyond this tracking error
    brake_fraction: 0.8  # safe stop brakes with 80 % of the peak torque
    feedforward: true  # false: PD alone (for comparison, bench/bench_streaming.py)
    lag_compensation: true  # sample the feed-forward one torque-loop lag ahead
    settle_window: 0.3  # s at rest before the object counts as settled
    settle_timeout: 3.0  # s after the plan's end to wait for the object to settle
    settle_speed: 0.01  # m/s
    settle_rate: 0.05  # rad/s
    goal_tolerance_position: 0.01  # m (issue 4: 1 cm)
    goal_tolerance_angle: 0.05236  # rad (issue 4: 3 degrees)
    joint_state_timeout: 0.5  # s

nsk_driver:
  ros__parameters:
    config_dir: ""
    joint_name: arm_joint
    frame_id: world
    object_frame_id: object
    diagnostics_period: 0.5  # s
    servo_rate: 1000.0  # Hz: fixed servo and simulation step of 1 ms
    timer_period: 0.002  # s: the servo timer; each call catches the simulation up to the clock
    max_catch_up: 0.5  # s: longer stalls are skipped, not replayed
    # PD gains: natural frequency 60 rad/s, damping 0.8 with J_total = 0.748 kg m^2
    # (kp = J w^2, kd = 2 zeta J w); stable with the 1 ms torque lag (kd > lag * kp), and
    # still with a 4 ms one.
    kp: 2700.0  # N m/rad
    kd: 72.0  # N m s/rad
    # The "true" motor: nominal (arm.yaml) times these factors.
    inertia_scale: 1.0
    viscous_scale: 1.0
    coulomb_scale: 1.0
    torque_lag_scale: 1.0
    peak_torque_scale: 1.0
    # Object simulator substep: 1 ms gives the same final poses as 0.1 ms on the paper's
    # tasks (events are located by bisection either way) at a quarter of the cost in roll.
    object_substep: 0.001  # s
    # mu_true: not set here: the default is world.yaml's mu_true.
    command_timeout: 0.02  # s past the newest setpoint while moving: the stream has stopped
    brake_fraction: 0.8  # fault stop brakes with 80 % of the peak torque
    state_rate: 200.0  # Hz, /joint_states
    odom_rate: 100.0  # Hz, /object/odom
    contact_period: 0.5  # s, /object/contact at least this often (and on every change)
    odom_noise_position: 0.0  # m (standard deviation)
    odom_noise_angle: 0.0  # rad
    odom_noise_seed: 1
    initial_task: ""  # empty = arm at rest at 0 rad, no object until a reset

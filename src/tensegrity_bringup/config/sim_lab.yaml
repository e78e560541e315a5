# Parameters of the whole graph on the simulated lab (ROS 2 params-file format).
# Every node but sim_lab runs on the simulated clock that sim_lab publishes on /clock.
sim_lab:
  ros__parameters:
    use_sim_time: false
    real_time_factor: 10.0
    seed: 0
    noise: default
    robot: paper2020  # the calibrated default (tensegrity_sim.robots); v1: the first robot
    qtm_port: 22223
    qtm_frequency: 300.0
    clock_period: 0.02
    clock_wall_period: 0.025  # faster than real time: /clock at most every 25 ms of wall time
    # /sim/rigid_bodies + /sim/robot_pose at 2 Hz (every 150th frame): the rate the bags keep
    # (trial_recorder max_rates); each is two messages built and sent on the physics thread
    ground_truth_divisor: 150
    arena_radius: 1.0
    max_mocap_lag: 0.25
    # the pacing subscription to /mocap/rigid_bodies: reliable like the sim graph's bridge (a
    # lost newest sample would hold the physics until the stream counts as quiet, 1 s wall)
    pacing_qos: reliable
motor_driver:
  ros__parameters:
    use_sim_time: true
    # Lockstep with the simulated lab: the driver asks sim_lab to hold its physics at motors-on
    # (before the start is written) and at motors-off (until the stop is written), so a 10 s
    # drive is 10 s of physics at any speed-up (tensegrity_driver/sim_lockstep.py).
    sim_lockstep: true
    # a hold before a drive is confirmed once the lab reached the drive's scheduled start (the
    # planner's lab_schedule): up to the whole cooldown of physics on a loaded machine
    sim_lockstep_timeout: 10.0
qtm_bridge:
  ros__parameters:
    use_sim_time: true
    port: 22223
    # Per-body PoseStamped topics cost 3 more messages per frame in every subscriber; the
    # accelerated sim graph keeps only /mocap/rigid_bodies (it holds every pose). Set true to
    # inspect /mocap/<body>/pose live.
    publish_poses: false
    # The simulated camera clock is the lab clock (/clock): a frame's stamp is its QTM time
    # exactly (an offset anchored at the first frame would be off by the /clock lag then).
    time_source: qtm_clock
    max_clock_drift: 30.0
    # Reliable on the loopback graph: the descriptor and the recorder (both reliable on
    # /mocap/rigid_bodies here) get every frame, so a trial's behavior is computed from exactly
    # the frames its bag holds. Best-effort subscribers (sim_lab pacing, live view) still match.
    # Accelerated runs (demo, benchmarks) also ask QTM for a divided stream
    # (stream_rate FrequencyDivisor:n); real time keeps AllFrames (300 Hz).
    qos: reliable
behavior_descriptor:
  ros__parameters:
    use_sim_time: true
    yaw_reference: strut_1
    min_tracking_quality: 0.9
    reliable: true
    # as deep as the bridge's reliable writer: a descriptor starved on a busy machine at speed
    # catches up instead of losing frames its trial's bag holds
    queue_depth: 10000
trial_recorder:
  ros__parameters:
    use_sim_time: true
    close_timeout: 10.0
    # reliable /mocap/rigid_bodies on this graph: a queue deep enough for the backlog of a
    # recorder starved on a busy machine at speed (1000 lost frames mid-trial under load)
    queue_depth: 10000
    # the robot's topics, relative (a fleet's robot_i: /robot_i/sim/rigid_bodies)
    best_effort_topics: [mocap/strut_1/pose, mocap/strut_2/pose, mocap/strut_3/pose,
                         sim/rigid_bodies, sim/robot_pose, motors/telemetry]
viz_publisher:
  ros__parameters:
    use_sim_time: true
live_view:
  ros__parameters:
    use_sim_time: true
    host: 127.0.0.1
    port: 8765
map_elites:
  ros__parameters:
    use_sim_time: true
    protocol: paper
    n_shared: 100
    n_arm: 400
    duration: 10.0
    cooldown: 2.0
    seed: 0
    # Deterministic mode (simulated lab only): sim_lab starts every drive exactly `cooldown`
    # after the previous one's end, holding its physics until the drive begins, so the same
    # seed gives the same experiment (README "Deterministic mode"). Never on a real lab.
    lab_schedule: true
    results_dir: results

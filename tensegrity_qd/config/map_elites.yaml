map_elites:
  ros__parameters:
    protocol: paper               # paper | map_elites | random | repeatability
    n_shared: 100                 # shared random trials (phase 1)
    n_arm: 400                    # trials per arm
    sigma: 25.0                   # Gaussian mutation, speed units
    threshold: 100                # skip trials whose f1 + f2 + f3 is below this
    duration: 10.0                # motor run time, s (ROS clock)
    cooldown: 5.0                 # s between trials
    seed: 0
    interleave_arms: true         # alternate mutation and random-control trials
    max_retries: 2                # retries of a failed (tracking lost / driver fault) trial
    grid_bins: [12, 12, 6]
    grid_lower: [-0.36, -0.36, -3.141592653589793]
    grid_upper: [0.36, 0.36, 3.141592653589793]
    fitness_mode: sum             # sum (0..3, the paper's) | mean (0..1)
    results_dir: results
    experiment_id: ""             # "" = new; an existing id resumes it
    exit_when_done: true
    record: true
    server_timeout: 60.0
    drive_timeout_margin: 60.0
    yaw_reference: strut_1
    bodies: [strut_1, strut_2, strut_3]  # the tracked struts (the robot's pose: centroid)
    # Re-centring (README "Unattended experiments"): walk the robot back from the arena's edge
    # before a trial with the repertoire so far; false = the paper's behaviour (a person does it).
    recentre: true
    arena_radius: 1.0             # m, the tracked arena around arena_centre
    arena_centre: [0.0, 0.0]      # m, mocap frame
    recentre_radius: 0.7          # m from the centre beyond which the robot is walked back
    recentre_tolerance: 0.25      # m: ... until this close to the centre
    recentre_max_steps: 6         # step budget of one walk
    recentre_min_elites: 5        # fewer elites so far: too thin to walk back (the assistant does it)

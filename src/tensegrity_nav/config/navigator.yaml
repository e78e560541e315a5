# Parameters of the `navigator` node (tensegrity_nav). REP 103 units: metres, seconds, radians.
navigator:
  ros__parameters:
    use_sim_time: true
    experiment_dir: ""            # experiment folder holding checkpoint.json (required)
    arm: map_elites               # archive of that experiment to drive with
    corrected: false              # true: its corrected repertoire (needs the experiment's reeval_k re-runs)
    adapt: true                   # GP correction of the elites' displacements (false = baseline)
    results_dir: results/navigation  # bags: <results_dir>/<episode_id>/step_NNN
    record: true                  # one bag per step through /recorder/trial
    arena_radius: 1.0             # m, circular arena in the mocap frame
    arena_centre: [0.0, 0.0]      # m
    edge_margin: 0.15             # m inside the edge where positions start to be penalised
    tolerance: 0.10               # m, default goal tolerance (goal field 0)
    max_steps: 10                 # default step budget (goal field 0)
    cooldown: 2.0                 # s (ROS clock) after each step before the pose is taken
    pose_max_age: 1.0             # s, oldest mocap pose accepted as current
    server_timeout: 60.0          # s to wait for the driver, descriptor and recorder
    horizon: 2                    # steps looked ahead by the planner
    beam: 24                      # states kept per depth of the beam search
    step_cost: 0.03               # m of cost per step (fewer steps preferred)
    edge_weight: 4.0              # cost per m of intrusion into the edge margin
    edge_from_target: true        # ... only deeper into the margin than the target itself
    uncertainty_weight: 0.5       # cost per m of predicted positional std
    gp_length_scale: 0.2          # GP length scale in normalised descriptor units
    bodies: [strut_1, strut_2, strut_3]
    yaw_reference: strut_1        # must match the behavior_descriptor's
    mocap_topic: /mocap/rigid_bodies
    frame_id: mocap               # frame of the /viz/navigation markers (the mocap frame)

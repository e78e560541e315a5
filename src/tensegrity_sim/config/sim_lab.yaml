sim_lab:
  ros__parameters:
    real_time_factor: 1.0         # 0 = as fast as the graph keeps up
    seed: 0
    noise: default                # default (the robot's own noise model) | none
    robot: paper2020              # simulated robot: paper2020 (default) | v1 | path to a robot .json
    tracking_noise_m: 0.0
    robots: 1                     # robots hosted; N > 1: robot_1..robot_N, each its own world,
                                  # struts R<i>-Strut-<k>, bodies r<i>_strut_<k>, topics /robot_<i>/...
    robot_spacing: 3.0            # m between the robots' arenas (robot i at ((i - 1) * spacing, 0))
    fleet_file: ""                # write the fleet file of the robots here ("" = none)
    bodies: [strut_1, strut_2, strut_3]
    qtm_host: 127.0.0.1
    qtm_port: 22223
    qtm_frequency: 300.0
    clock_period: 0.01            # sim seconds between /clock messages
    ground_truth_divisor: 6       # /sim/rigid_bodies every N camera frames
    arena_radius: 1.0             # m; the robot is put back when it stops outside
    settle_delay: 1.0
    max_mocap_lag: 0.25           # sim s the mocap stream may lag before the physics waits (0 = off)
    pacing_qos: sensor_data       # that subscription's QoS: sensor_data | reliable (bridge reliable)
    # Deterministic resume (demo sets them; sim only, README "Deterministic mode"):
    state_dir: ""                 # snapshot of the lab at every drive's end here ("" = none)
    resume_after: -1.0            # >= 0: continue from the snapshot of the drive that ended then
    state_keep: 10                # snapshots kept (newest; 0 = all)
    stats_file: ""                # at exit: JSON figures of every pause of the physics
    dbus_socket: ""               # "" = /tmp/tensegrity_qd_sim/domain<ROS_DOMAIN_ID>/system_bus_socket
    ble_encoding: ascii
    ble_terminator: ""
    ble_watchdog_timeout: 0.5     # s: strut motor off without a command/keep-alive (0 = none)
    frame_id: mocap
    # Damage of the robot (settable at runtime too, like the faults; see physics.Damage):
    motor_gains: [1.0, 1.0, 1.0]  # fraction of each motor's commanded rotor speed (0 = dead)
    floor_friction: 1.0           # factor on the strut-floor sliding friction (0.05..5)

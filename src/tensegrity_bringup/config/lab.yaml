# Parameters of the whole graph in the real lab (ROS 2 params-file format). EDIT THE MARKED LINES
# for your lab; everything else is the paper's protocol and our defaults. Wall clock everywhere
# (use_sim_time: false); mocap stamps are QTM camera time mapped onto it by the bridge.
motor_driver:
  ros__parameters:
    use_sim_time: false
    strut_names: [strut_1, strut_2, strut_3]   # order of p = (f1, f2, f3)
    struts:                                    # EDIT: each strut's BLE name, or its address
      strut_1: {ble_name: TQD-Strut-1, address: ""}   # address (AA:BB:..) wins when set
      strut_2: {ble_name: TQD-Strut-2, address: ""}
      strut_3: {ble_name: TQD-Strut-3, address: ""}
    # GATT service / characteristic UUIDs, encoding, kick and keep-alive settings of the strut
    # firmware: see tensegrity_driver/config/motor_driver.yaml (defaults apply when unset).
qtm_bridge:
  ros__parameters:
    use_sim_time: false
    host: 127.0.0.1          # EDIT: address of the QTM computer
    port: 22223              # QTM RT protocol port (base port 22222 + 1)
    bodies: [strut_1, strut_2, strut_3]   # EDIT: the 6DOF body names as defined in QTM
    frame_id: mocap
    publish_poses: true      # per-body PoseStamped topics for inspection
behavior_descriptor:
  ros__parameters:
    use_sim_time: false
    bodies: [strut_1, strut_2, strut_3]   # same names as qtm_bridge.bodies
    yaw_reference: strut_1   # the strut whose heading is the robot's "front" (paper)
    min_tracking_quality: 0.9
trial_recorder:
  ros__parameters:
    use_sim_time: false
viz_publisher:
  ros__parameters:
    use_sim_time: false
live_view:
  ros__parameters:
    use_sim_time: false
    host: 127.0.0.1          # Foxglove WebSocket server (ws://127.0.0.1:8765)
    port: 8765
map_elites:
  ros__parameters:
    use_sim_time: false
    protocol: paper          # paper | map_elites | random | repeatability
    n_shared: 100
    n_arm: 400
    duration: 10.0           # s per trial
    cooldown: 5.0            # s between trials
    seed: 0
    emitter: gaussian        # the paper's uniform-elite Gaussian mutation
    results_dir: results     # EDIT: where experiment folders go
    recentre: true           # walk the robot back from the arena's edge (false: a person does it)
    arena_radius: 1.0        # EDIT: m, your tracked floor area around arena_centre
    arena_centre: [0.0, 0.0] # EDIT: m, in the QTM frame

# The simulated lab and every node of the Tensegrity QD graph, one process each.
# Used by the `graph` executable (tensegrity_bringup) and mirrored by launch/sim_lab.launch.py.
variables:
  dbus_socket: /tmp/tensegrity_qd_sim/domain${ROS_DOMAIN_ID}/system_bus_socket
nodes:
  - {name: sim_lab, package: tensegrity_sim, executable: sim_lab}
  - name: motor_driver
    package: tensegrity_driver
    executable: motor_driver
    env: {DBUS_SYSTEM_BUS_ADDRESS: "unix:path=${dbus_socket}"}
  - {name: qtm_bridge, package: mocap_bridge, executable: qtm_bridge}
  - {name: behavior_descriptor, package: tensegrity_qd, executable: behavior_descriptor}
  - {name: trial_recorder, package: tensegrity_qd, executable: trial_recorder}
  - {name: viz_publisher, package: tensegrity_live, executable: viz_publisher}
  # Foxglove WebSocket server (ws://127.0.0.1:8765); optional: `demo --no-live-view` drops it
  - {name: live_view, package: tensegrity_live, executable: live_view}
  - {name: map_elites, package: tensegrity_qd, executable: map_elites, wait: true}

# Navigation on the simulated lab (`make navigate`): the lab, the navigator, the live view and
# the goal sequence, one process each. Used by the `navigate` command (tensegrity_bringup) and
# mirrored by launch/navigate.launch.py.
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
  - {name: live_view, package: tensegrity_live, executable: live_view}
  - {name: navigator, package: tensegrity_nav, executable: navigator}
  - {name: nav_goals, package: tensegrity_nav, executable: nav_goals, wait: true}

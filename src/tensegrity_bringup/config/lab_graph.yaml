# The Tensegrity QD graph in the real lab: no sim_lab; the driver talks to the struts over the
# machine's BlueZ, the bridge to the QTM computer. Parameters: config/lab.yaml (edit it).
#   ros2 run tensegrity_bringup graph \
#     --graph $(ros2 pkg prefix tensegrity_bringup)/share/tensegrity_bringup/config/lab_graph.yaml \
#     --params-file <your edited copy of lab.yaml>
# Mirrored by launch/lab.launch.py.
nodes:
  - {name: motor_driver, package: tensegrity_driver, executable: motor_driver}
  - {name: qtm_bridge, package: mocap_bridge, executable: qtm_bridge}
  - {name: behavior_descriptor, package: tensegrity_qd, executable: behavior_descriptor}
  - {name: trial_recorder, package: tensegrity_qd, executable: trial_recorder}
  - {name: viz_publisher, package: tensegrity_live, executable: viz_publisher}
  - {name: live_view, package: tensegrity_live, executable: live_view}
  - {name: map_elites, package: tensegrity_qd, executable: map_elites, wait: true}

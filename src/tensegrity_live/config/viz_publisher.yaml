# viz_publisher: /viz/markers, /viz/struts, /viz/archive_image for Foxglove/Lichtblick/RViz.
viz_publisher:
  ros__parameters:
    mocap_topic: mocap/rigid_bodies  # relative: /robot_1/mocap/rigid_bodies under /robot_1
    marker_rate: 20.0          # Hz (steady clock) of /viz/markers and /viz/struts
    strut_length: 0.25         # m, cylinder length of a strut
    strut_radius: 0.008        # m
    yaw_reference: strut_1     # body whose yaw defines the start frame (as the descriptor's)
    grid_shape: [12, 12, 6]    # bins of dX, dY, dPsi (the planner's grid)
    fitness_max: 3.0           # top of the colour scale
    image_period: 1.0          # s (ROS clock) between re-sends of /viz/archive_image

# Behavior descriptor b = (dX, dY, dPsi) of one trial (Doney et al. 2020): displacement and yaw
# change between motors-on and motors-off, expressed in the robot's own frame at trial start.
# REP 103 units: metres and radians.

float64 dx                    # displacement along the robot's x axis at trial start, metres
float64 dy                    # displacement along the robot's y axis at trial start, metres
float64 dpsi                  # yaw change, unwrapped over the trial, reported in [-pi, pi], radians
float64 tracking_quality      # fraction 0..1 of frames in the window with every body tracked
uint32 frames                 # number of mocap frames in the window
builtin_interfaces/Time start # first frame used (ROS clock)
builtin_interfaces/Time end   # last frame used (ROS clock)
uint32 dropped_frames         # frames missing inside the window by QTM frame number (gaps = drops)
float64 stream_rate_hz        # rate of the mocap stream the descriptor received (camera / divisor)

# live_view: the ROS graph over the Foxglove WebSocket protocol (foxglove-sdk).
live_view:
  ros__parameters:
    host: 127.0.0.1            # bind address; keep 127.0.0.1 unless you mean to serve the network
    port: 8765                 # Foxglove's default; in use -> logged error, retried, node stays up
    server_name: tensegrity_qd
    allow_topics: [""]         # shell patterns ("/mocap/*"); empty = every topic
    deny_topics: [/parameter_events, "*/_action/*"]  # action internals are not .msg types
    # Per-channel caps for viewing ("/pattern:HZ"); recording is never decimated.
    # "*/" covers every robot's namespace too (/robot_1/mocap/rigid_bodies) and the root one
    rate_limits: ["*/mocap/rigid_bodies:30", "*/sim/rigid_bodies:30", "*/mocap/*/pose:30", "/clock:10"]
    default_max_rate: 0.0      # Hz cap of every other topic; 0 = forward every message
    discovery_period: 1.0      # s (steady clock) between graph scans
    retry_period: 5.0          # s (steady clock) between attempts to bind a busy port

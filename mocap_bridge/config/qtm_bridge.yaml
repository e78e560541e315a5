# qtm_bridge: Qualisys QTM RT 6DOF stream -> ROS 2 (defaults; loopback for the simulated lab).
qtm_bridge:
  ros__parameters:
    host: "127.0.0.1"            # QTM host (RT protocol, TCP)
    port: 22223                  # little-endian RT port (QTM base port 22222 + 1)
    version: "1.25"              # RT protocol version requested
    stream_rate: "AllFrames"     # AllFrames | Frequency:n | FrequencyDivisor:n
    component: "6D"              # 6D | 6DEuler | 6DRes | 6DEulerRes
    frame_id: "mocap"            # header.frame_id of every message
    qos: "sensor_data"           # sensor_data (best effort) | reliable
    bodies: [""]                 # QTM body names to publish; [""] or [] = all
    rename: [""]                 # "qtm_name:ros_name" entries
    time_source: "qtm"           # qtm (camera time mapped onto the ROS clock) | qtm_clock | receive
    max_clock_drift: 1.0         # s; re-anchor the QTM->ROS offset beyond this drift
    publish_poses: true          # also publish mocap/<body>/pose for tracked bodies
    reconnect_initial_delay: 0.5 # s
    reconnect_max_delay: 5.0     # s
    reconnect_backoff_factor: 2.0
    command_timeout: 5.0         # s, per RT command
    first_frame_timeout: 2.0     # s without a first frame after StreamFrames = not measuring
    stall_timeout: 1.0           # s without frames while streaming (wall and ROS clock) = stalled, reconnect
    max_held_silence: 30.0       # s: a ROS clock standing still (held sim lab) excuses silence this long at most
    diagnostics_period: 1.0      # s
    startup_grace: 15.0          # s: "QTM not listening" is INFO this long after start, then ERROR
    float32_precision: true      # poses rounded to the float32 precision QTM sends (bags compress 2x)
    stats_file: ""               # at exit: JSON figures of the stream (every frame gap on wall + ROS clock, stalls)

# trial_recorder: one rosbag2 directory (MCAP storage) per trial, written from raw CDR.
trial_recorder:
  ros__parameters:
    # Recorded topics as "topic:pkg/msg/Type". A relative topic is the robot's: it resolves in the
    # recorder's namespace (/robot_1/motors/state) and is named as with none (/motors/state) in
    # the bag; an absolute one (/qd/trial) is the experiment's. /clock is deliberately not
    # recorded: the log time of a stamped message is its header stamp (else its receive time on
    # the ROS clock), and replay publishes /clock from it.
    topics:
      - mocap/rigid_bodies:tensegrity_msgs/msg/RigidBodyArray
      - mocap/strut_1/pose:geometry_msgs/msg/PoseStamped
      - mocap/strut_2/pose:geometry_msgs/msg/PoseStamped
      - mocap/strut_3/pose:geometry_msgs/msg/PoseStamped
      - sim/rigid_bodies:tensegrity_msgs/msg/RigidBodyArray
      - sim/robot_pose:geometry_msgs/msg/PoseStamped
      - motors/command:tensegrity_msgs/msg/MotorCommand
      - motors/state:tensegrity_msgs/msg/MotorState
      - motors/telemetry:tensegrity_msgs/msg/StrutTelemetry
      - /qd/trial:tensegrity_msgs/msg/TrialRecord
      - /qd/archive_status:tensegrity_msgs/msg/ArchiveStatus
      - behavior:tensegrity_msgs/msg/Behavior
      - diagnostics:diagnostic_msgs/msg/DiagnosticArray
      # visualisation topics of tensegrity_live's viz_publisher (a bag shows the live picture)
      - viz/markers:visualization_msgs/msg/MarkerArray  # the robot's (relative)
      - viz/struts:geometry_msgs/msg/PoseArray
      - /viz/archive_image:sensor_msgs/msg/CompressedImage
      - /viz/navigation:visualization_msgs/msg/MarkerArray  # the navigator (tensegrity_nav)
    # Subscribed best-effort (sensor-data style; matches reliable and best-effort publishers).
    # Every other topic is subscribed reliable (needs a reliable publisher).
    best_effort_topics:
      - mocap/rigid_bodies
      - mocap/strut_1/pose
      - mocap/strut_2/pose
      - mocap/strut_3/pose
      - sim/rigid_bodies
      - sim/robot_pose
      - motors/telemetry
    queue_depth: 1000          # KEEP_LAST depth of every subscription (0.33 s at 3 kHz)
    open_timeout: 2.0          # s (steady clock): OPEN answers once the bag has its first mocap frame
    close_timeout: 2.0         # s (steady clock): CLOSE waits this long for the trial's TrialRecord
    max_trial_seconds: 120.0   # s (steady clock): no CLOSE by then -> bag closed as aborted; 0 = off
    planner_node: /map_elites  # bag closed as aborted when this node leaves the graph; "" = off
    drain_limit: 500           # messages taken per callback from a backlog (burst amortisation)
    # The streams taken every poll_period s (steady) from their queues instead of a wake-up per
    # message (0.05 cores less per 300 Hz topic), at once before an OPEN and a CLOSE, every
    # wait_poll_period s while one waits for the stream; poll_period 0: every topic on callbacks
    polled_topics: [mocap/rigid_bodies, mocap/strut_1/pose, mocap/strut_2/pose, mocap/strut_3/pose,
                    sim/rigid_bodies, sim/robot_pose, motors/telemetry]
    poll_period: 0.05
    wait_poll_period: 0.002
    watchdog_period: 0.5       # s (steady clock): period of the timeout / planner checks
    service: /recorder/trial     # a fleet robot's recorder serves recorder/trial (fleet file)
    # "topic:hz": recorded at most this often (log time). Derived /viz/* restate the mocap stream
    # (a replay through viz_publisher redraws them); the simulator's ground truth is sampled at
    # 2 Hz (no bag reader uses it; a real lab has none). The analysis topics are never capped.
    max_rates:
      - viz/markers:2
      - viz/struts:2
      - /viz/archive_image:0.2
      - sim/rigid_bodies:2
      - sim/robot_pose:2
    compression: zstd          # MCAP chunk compression: zstd | none
    # zstd level 1..22. 14: 0.37 MB per 10 s trial at 300 Hz (16's bag within 0.2 %) for ~0.2 CPU s
    # per MB of chunk, 73 % of 16's; 3: a hundredth of 16's CPU (a recorder fed thousands of
    # messages/s keeps up better), 11 % larger
    compression_level: 14
    # s (wall): a chunk is closed and flushed to disk once this old, so a killed recorder loses at
    # most the last chunk_period s of its trial (resume repairs the bag and redoes the trial)
    chunk_period: 2.0
    # bytes of messages: a chunk is also closed once it holds this much (1024..1048576), so one
    # compression holds the recorder's thread briefly at any message rate (0.07 s at level 16)
    chunk_size: 262144
    # a chunk's messages written topic by topic, each in arrival order (MCAP leaves the order in a
    # chunk free; rosbags, mcap and ros2 bag read log-time order from the indexes): 2 % smaller
    group_by_topic: true

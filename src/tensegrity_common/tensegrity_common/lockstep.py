"""The lockstep protocol between the motor driver and the simulated lab (names and QoS, once).

The driver (`tensegrity_driver.sim_lockstep`) publishes holds, the lab (`tensegrity_sim`) answers
with the sim time its physics holds at; both carry rosgraph_msgs/Clock. The planner's schedule
(``REST_TOPIC``, std_msgs/Float64, deterministic mode): ``rest`` > 0 puts the robot back at its
start pose at the next streamed frame and makes every drive start exactly ``rest`` s after the
previous one ended (the first: after that frame); the lab runs the rest and holds there until the
drive begins. 0 ends the schedule. When a schedule begins the lab says so on ``SCHEDULED_TOPIC``
(std_msgs/String, JSON ``{"rest", "restored", "start"}``: whether it put the robot at its start
pose or restored a resumed experiment's snapshot, and the lab time (s) of the next drive's
scheduled start, null: when it comes).
"""

from rclpy.qos import QoSProfile, ReliabilityPolicy

HOLD_TOPIC = "/sim/lockstep/hold"  # driver -> lab: do not step past this sim time (0: release)
HELD_TOPIC = "/sim/lockstep/held"  # lab -> driver: the sim time the physics now holds at
REST_TOPIC = "/sim/lockstep/rest"  # planner -> lab: rest between drives (s; 0: no schedule)
SCHEDULED_TOPIC = "/sim/lockstep/scheduled"  # lab -> planner: how the schedule began (JSON)
LOCKSTEP_QOS = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)

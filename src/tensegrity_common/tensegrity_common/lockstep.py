"""The lockstep protocol between the motor driver and the simulated lab (names and QoS, once).

The driver (`tensegrity_driver.sim_lockstep`) publishes holds, the lab (`tensegrity_sim`) answers
with the sim time its physics holds at; both carry rosgraph_msgs/Clock.
"""

from rclpy.qos import QoSProfile, ReliabilityPolicy

HOLD_TOPIC = "/sim/lockstep/hold"  # driver -> lab: do not step past this sim time (0: release)
HELD_TOPIC = "/sim/lockstep/held"  # lab -> driver: the sim time the physics now holds at
LOCKSTEP_QOS = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)

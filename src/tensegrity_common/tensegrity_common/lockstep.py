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

A fleet (several robots on one lab clock): the lab holds every robot's physics at any robot's
scheduled start until that robot's drive begins, so a late hand-off never moves a start on the
lab clock. A robot whose next drive waits for the others (its planner waits for their results, or
for their re-centring walks) must not hold them there: its planner says so on ``IDLE_TOPIC``
(std_msgs/Float64): < 0 idle (the lab does not hold for its start; it waits there, its world
frozen); t >= 0 a drive is pending again: the lab holds for its start, not before lab time t (s;
0: at once). The planner that ends the wait names t: its own next start, where the lab holds
anyway, so the pending drive starts at a lab time that does not depend on the wall clock. Sent
for a robot that is not idle, t > 0 means *not before t*: the robot that names the fleet's first
start (the latest of the robots' first scheduled starts) sends it for itself, so every robot's
first drive starts at t whichever schedule the lab began first.

The names are relative: each resolves in its node's namespace, so a robot with no namespace
uses ``/sim/lockstep/hold`` etc. (the one-robot lab) and a fleet's robot under ``/robot_2`` uses
``/robot_2/sim/lockstep/hold``: its own driver, planner client and lab robot
(``sim_lab`` with ``robots: N`` listens per robot; :func:`robot_topic`).
"""

from rclpy.qos import QoSProfile, ReliabilityPolicy

HOLD_TOPIC = "sim/lockstep/hold"  # driver -> lab: do not step past this sim time (0: release)
HELD_TOPIC = "sim/lockstep/held"  # lab -> driver: a hold-now applied: the sim time held at
REST_TOPIC = "sim/lockstep/rest"  # planner -> lab: rest between drives (s; 0: no schedule)
SCHEDULED_TOPIC = "sim/lockstep/scheduled"  # lab -> planner: how the schedule began (JSON)
IDLE_TOPIC = "sim/lockstep/idle"  # planner -> lab: < 0 idle; t >= 0 drive pending from lab time t
LOCKSTEP_QOS = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)


def robot_topic(name: str, namespace: str = "") -> str:
    """Absolute name of a robot's topic (no namespace: ``/sim/lockstep/hold``).

    ``robot_topic(HOLD_TOPIC, "robot_2")`` is ``/robot_2/sim/lockstep/hold``.
    """
    ns = namespace.strip("/")
    return f"/{ns}/{name.lstrip('/')}" if ns else f"/{name.lstrip('/')}"

"""`viz_publisher` node: standard visualisation topics of the robot and the archive.

Publishes (all reliable, so the trial recorder records them and a bag opened in Foxglove or
Lichtblick shows the same picture offline):

* ``viz/markers`` (visualization_msgs/MarkerArray): the tracked struts as cylinders at their
  mocap poses, the robot's centroid trail since the motors of the current trial turned on, the
  robot frame at trial start (x red, y green, z blue) and a trial label;
* ``viz/struts`` (geometry_msgs/PoseArray): the struts' poses;
* ``viz/base_link`` (geometry_msgs/TransformStamped): the robot's body frame (REP 105
  ``base_link``, ``robot_1/base_link`` in namespace ``/robot_1``) in the mocap frame: centroid,
  yaw of ``yaw_reference``; Foxglove's 3-D panel draws it as a transform;
* ``/viz/archive_image`` (sensor_msgs/CompressedImage, PNG): Fig. 5-style heatmaps of every arm,
  rebuilt after each ``/qd/trial`` and re-sent every ``image_period`` s of the ROS clock
  (``archive_image``: ``shared``, the default; ``own``: the robot's own archive of a fleet with
  per-robot archives, relative ``viz/archive_image`` from its records on relative ``qd/trial``;
  ``none``: no image, a fleet's other robots when they share one archive: one image per archive).

The robot's names are relative (``viz/markers``, ``mocap/rigid_bodies``, ``motors/state``): with
no namespace they are ``/viz/markers`` etc. as ever; one viz_publisher per robot under
``/robot_1``, ``/robot_2`` draws every robot in one scene (``/robot_1/viz/markers``, the label
naming the robot). The experiment's are absolute (``/qd/trial``, ``/viz/archive_image``).

Marker frames come from the mocap message's ``frame_id`` (no TF: there is no tf2 wheel). The mocap stream
is sampled at ``marker_rate`` Hz of the steady clock from a depth-1 subscription on a helper node
no executor spins, so the 300 Hz stream costs ``marker_rate`` wake-ups per second. The drawing is
done by the ROS-free :mod:`tensegrity_live.markers` and :mod:`tensegrity_live.heatmap`.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

from builtin_interfaces.msg import Duration
from geometry_msgs.msg import Point, Pose, PoseArray, TransformStamped
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, QoSProfile, qos_profile_sensor_data
from sensor_msgs.msg import CompressedImage
from std_msgs.msg import ColorRGBA, Header
from visualization_msgs.msg import Marker, MarkerArray

from tensegrity_common import helper_node
from tensegrity_live import heatmap
from tensegrity_live.markers import (
    DELETEALL,
    BodyPose,
    MarkerSpec,
    TrialTrail,
    robot_frame_id,
    robot_pose,
    strut_markers,
)
from tensegrity_live.node_main import run
from tensegrity_msgs.msg import MotorState, RigidBodyArray, TrialRecord

NODE_NAME = "viz_publisher"
MARKERS_TOPIC = "viz/markers"
STRUTS_TOPIC = "viz/struts"
BASE_LINK_TOPIC = "viz/base_link"
IMAGE_TOPIC = "/viz/archive_image"  # archive_image shared; own: relative viz/archive_image


def bodies_of(msg: Any) -> list[BodyPose]:
    """RigidBodyArray → BodyPose list."""
    out = []
    for body in msg.bodies:
        p, q = body.pose.position, body.pose.orientation
        out.append(BodyPose(body.name, (p.x, p.y, p.z), (q.x, q.y, q.z, q.w), bool(body.tracked)))
    return out


def to_marker(spec: MarkerSpec, header: Header) -> Marker:
    """MarkerSpec → visualization_msgs/Marker."""
    m = Marker()
    m.header = header
    m.ns, m.id, m.type, m.action = spec.ns, spec.id, spec.type, spec.action
    m.pose.position.x, m.pose.position.y, m.pose.position.z = spec.position
    o = m.pose.orientation
    o.x, o.y, o.z, o.w = spec.orientation
    m.scale.x, m.scale.y, m.scale.z = spec.scale
    m.color = ColorRGBA(r=spec.colour[0], g=spec.colour[1], b=spec.colour[2], a=spec.colour[3])
    m.points = [Point(x=p[0], y=p[1], z=p[2]) for p in spec.points]
    m.text = spec.text
    m.lifetime = Duration()
    return m


def pose_array(bodies: Sequence[BodyPose], header: Header) -> PoseArray:
    """The finite body poses as a PoseArray."""
    msg = PoseArray()
    msg.header = header
    for b in bodies:
        if not all(math.isfinite(v) for v in (*b.position, *b.orientation)):
            continue
        pose = Pose()
        pose.position.x, pose.position.y, pose.position.z = b.position
        o = pose.orientation
        o.x, o.y, o.z, o.w = b.orientation
        msg.poses.append(pose)
    return msg


class VizPublisher(Node):
    """Markers, strut poses and the archive picture."""

    def __init__(self) -> None:
        super().__init__(NODE_NAME)
        d = self.declare_parameter
        mocap_topic = str(d("mocap_topic", "mocap/rigid_bodies").value)
        self.marker_rate = float(d("marker_rate", 20.0).value)
        self.strut_length = float(d("strut_length", 0.25).value)
        self.strut_radius = float(d("strut_radius", 0.008).value)
        yaw_reference = str(d("yaw_reference", "strut_1").value)
        shape = [int(v) for v in d("grid_shape", [12, 12, 6]).value]
        fitness_max = float(d("fitness_max", 3.0).value)
        image_period = float(d("image_period", 1.0).value)
        archive_image = str(d("archive_image", "shared").value)  # shared | own | none
        image_topics = heatmap.archive_image_topics(archive_image)
        if self.marker_rate <= 0 or image_period <= 0:
            raise ValueError("marker_rate and image_period must be > 0")
        if self.strut_length <= 0 or self.strut_radius <= 0:
            raise ValueError("strut_length and strut_radius must be > 0 (metres)")
        if len(shape) != 3:
            raise ValueError(f"grid_shape must have 3 entries (dX, dY, dPsi bins), got {shape}")
        self.view = heatmap.ArchiveView(
            shape=(shape[0], shape[1], shape[2]), fitness_max=fitness_max
        )
        self.trail = TrialTrail(yaw_reference=yaw_reference)
        self.yaw_reference = yaw_reference
        self.robot = self.get_namespace().strip("/")  # "" for one robot with no namespace
        self.frame_id = robot_frame_id(self.robot)
        self._reset_markers = True
        self._driving = False
        self.image: CompressedImage | None = None

        self.marker_pub = self.create_publisher(MarkerArray, MARKERS_TOPIC, 10)
        self.struts_pub = self.create_publisher(PoseArray, STRUTS_TOPIC, 10)
        self.image_pub = (None if image_topics is None
                          else self.create_publisher(CompressedImage, image_topics[0], 2))  # fmt: skip
        self.frame_pub = self.create_publisher(TransformStamped, BASE_LINK_TOPIC, 10)
        latched = QoSProfile(depth=10, durability=DurabilityPolicy.TRANSIENT_LOCAL)
        # the records of the archive drawn (any: the trial label's count when none is drawn)
        trial_topic = "/qd/trial" if image_topics is None else image_topics[1]
        self.create_subscription(TrialRecord, trial_topic, self._on_trial, latched)
        self.create_subscription(MotorState, "motors/state", self._on_motor_state, 10)
        self.sampler = helper_node(self, "sampler")  # no executor spins it
        sensor = QoSProfile(depth=1, reliability=qos_profile_sensor_data.reliability)
        self._mocap = self.sampler.create_subscription(
            RigidBodyArray, mocap_topic, lambda _: None, sensor
        )
        steady = Clock(clock_type=ClockType.STEADY_TIME)
        self.create_timer(1.0 / self.marker_rate, self._tick, clock=steady)
        self.create_timer(image_period, self._republish_image)
        self._publish_image(self.get_clock().now().to_msg())
        names = ", ".join(
            self.resolve_topic_name(t) for t in (MARKERS_TOPIC, STRUTS_TOPIC, BASE_LINK_TOPIC)
        )
        image = (f"no archive image (archive_image {archive_image})" if image_topics is None
                 else f"{self.resolve_topic_name(image_topics[0])} ({archive_image} archive, from "
                 f"{self.resolve_topic_name(image_topics[1])}) after every trial and every "
                 f"{image_period:g} s")  # fmt: skip
        self.get_logger().info(
            f"viz_publisher: {names} at {self.marker_rate:g} Hz from "
            f"{self.resolve_topic_name(mocap_topic)} (frame {self.frame_id}); {image}"
        )

    def _on_motor_state(self, msg: Any) -> None:
        driving = bool(msg.driving)
        if driving and not self._driving:
            label = f"trial {self.view.last_trial_id + 1}"
            self.trail.start(f"{self.robot} {label}" if self.robot else label)
            self._reset_markers = True
        self._driving = driving

    def _on_trial(self, msg: Any) -> None:
        if msg.phase == "recentre":  # the planner walking the robot back: not a trial
            return
        self.view.add(
            msg.experiment_id,
            msg.protocol,
            msg.arm,
            int(msg.trial_id),
            int(msg.status),
            list(msg.bin_index),
            float(msg.fitness),
        )
        self._publish_image(msg.header.stamp)

    def _publish_image(self, stamp: Any) -> None:
        if self.image_pub is None:
            return
        img = CompressedImage()
        img.header.stamp = stamp
        img.header.frame_id = "archive"
        img.format = "png"
        img.data = heatmap.encode_png(heatmap.render(self.view))
        self.image = img
        self.image_pub.publish(img)

    def _republish_image(self) -> None:
        if self.image is not None and self.image_pub is not None:
            self.image.header.stamp = self.get_clock().now().to_msg()
            self.image_pub.publish(self.image)

    def _tick(self) -> None:
        newest = None
        handle = self._mocap.handle
        with handle:
            while (taken := handle.take_message(RigidBodyArray, False)) is not None:
                newest = taken[0]
        if newest is None:
            return
        bodies = bodies_of(newest)
        self.trail.add(bodies)
        header = newest.header
        specs = strut_markers(bodies, self.strut_length, self.strut_radius) + self.trail.markers()
        markers = MarkerArray()
        if self._reset_markers:
            markers.markers.append(to_marker(MarkerSpec("", 0, 0, action=DELETEALL), header))
            self._reset_markers = False
        markers.markers += [to_marker(s, header) for s in specs]
        self.marker_pub.publish(markers)
        self.struts_pub.publish(pose_array(bodies, header))
        pose = robot_pose(bodies, self.yaw_reference)
        if pose is not None:
            frame = TransformStamped()
            frame.header = header
            frame.child_frame_id = self.frame_id
            t, q = frame.transform.translation, frame.transform.rotation
            t.x, t.y, t.z = pose[0]
            q.x, q.y, q.z, q.w = pose[1]
            self.frame_pub.publish(frame)

    def close(self) -> None:
        """Destroy the helper node."""
        self.sampler.destroy_node()


def main(args: list[str] | None = None) -> None:
    """Entry point of the `viz_publisher` executable."""
    run("viz_publisher", VizPublisher, args)


if __name__ == "__main__":
    main()

"""The node's topic table and the ROS 2 messages of one simulation sample.

Shared by the live node and by the MCAP writers, so a recording from the node
and one from the offline CLI hold the same topics, types and content.
"""

from __future__ import annotations

import dataclasses
import json
import math

import numpy as np
from builtin_interfaces.msg import Time
from geometry_msgs.msg import Point, PoseStamped, Quaternion, Vector3, Vector3Stamped
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import Imu
from std_msgs.msg import ColorRGBA, Float64MultiArray, MultiArrayDimension, String
from visualization_msgs.msg import Marker, MarkerArray

from ..core.analysis import Event, EventKind
from ..core.parameters import box_sides_of_moments
from ..core.trajectory import ADIABATIC_CSV_COLUMNS, Trajectory

#: telemetry: reliable, keep the last 10 (a slow subscriber skips, never stalls the sim)
TELEMETRY_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10,
                           reliability=ReliabilityPolicy.RELIABLE,
                           durability=DurabilityPolicy.VOLATILE)
#: events: reliable and transient-local, so a late subscriber still gets the last 100
EVENTS_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=100,
                        reliability=ReliabilityPolicy.RELIABLE,
                        durability=DurabilityPolicy.TRANSIENT_LOCAL)
#: /clock: reliable keep-last 1; rclpy's own sim-time subscriber (best effort, depth 1) matches it
CLOCK_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1,
                       reliability=ReliabilityPolicy.RELIABLE,
                       durability=DurabilityPolicy.VOLATILE)


@dataclasses.dataclass(frozen=True)
class Topic:
    """One published topic: name relative to the node, message class, QoS."""

    name: str
    msg_type: type
    qos: QoSProfile

    @property
    def type_name(self) -> str:
        """Type as ``pkg/msg/Type``."""
        module = self.msg_type.__module__.split(".")[0]
        return f"{module}/msg/{self.msg_type.__name__}"


# what each carries: the README's topic table
ORIENTATION = Topic("~/orientation", Quaternion, TELEMETRY_QOS)
POSE = Topic("~/pose", PoseStamped, TELEMETRY_QOS)
PRINCIPAL_MOMENTS = Topic("~/principal_moments", Float64MultiArray, TELEMETRY_QOS)
INERTIA = Topic("~/inertia", Float64MultiArray, TELEMETRY_QOS)
ENERGY = Topic("~/energy", Float64MultiArray, TELEMETRY_QOS)
TEMPERATURE = Topic("~/temperature", Float64MultiArray, TELEMETRY_QOS)
ANGULAR_VELOCITY = Topic("~/angular_velocity", Vector3Stamped, TELEMETRY_QOS)
IMU = Topic("~/imu", Imu, TELEMETRY_QOS)
MARKERS = Topic("~/markers", MarkerArray, TELEMETRY_QOS)
EVENTS = Topic("~/events", String, EVENTS_QOS)
CLOCK = Topic("/clock", Clock, CLOCK_QOS)
#: every topic the node publishes, in the README's order
TOPICS = (ORIENTATION, POSE, PRINCIPAL_MOMENTS, INERTIA, ENERGY, TEMPERATURE, ANGULAR_VELOCITY, IMU, MARKERS, EVENTS,
          CLOCK)

#: markers are for eyes: at most this many per second — of wall time from sim_node, of
#: simulation time in offline recordings (which have no wall clock)
MARKER_RATE = 25.0
#: the ~/energy array in order: each column's label and the Trajectory attribute it holds
ENERGY_COLUMNS = (("K_rot", "rotational_energy"), ("K_dil", "dilational_energy"), ("V_el", "elastic_energy"),
                  ("E_mech", "mechanical_energy"), ("E_dissipated", "dissipated_energy"))
ENERGY_LABELS = tuple(label for label, _ in ENERGY_COLUMNS)
MOMENT_LABELS = ("M1", "M2", "M3")
#: the ~/temperature array: T (the bath's, or the adiabatic body's ℰ/C); an adiabatic body adds ℰ = C·T
#: (the CSV's column names, core/trajectory.py)
TEMPERATURE_LABELS = ADIABATIC_CSV_COLUMNS[-2:-1]
ADIABATIC_TEMPERATURE_LABELS = ADIABATIC_CSV_COLUMNS[-2:]
INERTIA_LABELS = ("I1", "I2", "I3")
AXIS_RGBA = ((0.9, 0.1, 0.1, 1.0), (0.1, 0.75, 0.1, 1.0), (0.15, 0.35, 0.95, 1.0))
# An exact simulation: variances at the integrator's accuracy, not 0 (= "unknown").
IMU_VARIANCE = 1e-12


#: builtin_interfaces/Time (every stamp, /clock) and MCAP log times count nanoseconds
STAMPS_PER_SECOND = 1_000_000_000


def stamp_ns(t: float) -> int:
    """Simulation time in seconds as the nearest whole nanosecond."""
    return int(round(t * STAMPS_PER_SECOND))


def stamp(t: float) -> Time:
    """Simulation time in seconds as builtin_interfaces/Time."""
    sec, nanosec = divmod(stamp_ns(t), STAMPS_PER_SECOND)
    return Time(sec=sec, nanosec=nanosec)


def _labelled(values, labels: tuple[str, ...], name: str) -> Float64MultiArray:
    msg = Float64MultiArray()
    msg.layout.dim = [MultiArrayDimension(label=f"{name}: " + ",".join(labels), size=len(labels),
                                          stride=len(labels))]
    msg.data = [float(v) for v in values]
    return msg


def _arrow(ident: int, direction, length: float, rgba, frame: str) -> Marker:
    m = Marker()
    m.header.frame_id = frame
    m.ns = "quasirigid_sim"
    m.id = ident
    m.type = Marker.ARROW
    m.action = Marker.ADD
    m.points = [Point(), Point(x=float(direction[0] * length), y=float(direction[1] * length),
                               z=float(direction[2] * length))]
    m.scale = Vector3(x=0.04, y=0.08, z=0.1)   # shaft and head diameters, head length
    m.color = ColorRGBA(r=rgba[0], g=rgba[1], b=rgba[2], a=rgba[3])
    m.pose.orientation.w = 1.0
    return m


@dataclasses.dataclass
class Sample:
    """Everything published for one simulation time, as plain numbers."""

    t: float
    quaternion: np.ndarray
    moments: np.ndarray
    inertia: np.ndarray
    energies: np.ndarray
    angular_velocity: np.ndarray
    angular_velocity_body: np.ndarray
    principal_axes: np.ndarray
    angular_momentum: np.ndarray
    mass: float
    temperature: float = 0.0
    #: ℰ = C·T of an adiabatic body; None in a bath (its thermal energy is not the body's)
    thermal_energy: float | None = None

    @classmethod
    def from_trajectory(cls, traj: Trajectory, i: int) -> Sample:
        """Sample ``i`` of a trajectory."""
        return cls(
            t=float(traj.t[i]),
            quaternion=traj.quaternion[i],
            moments=traj.moments[i],
            inertia=traj.inertia[i],
            energies=np.array([getattr(traj, attribute)[i] for _, attribute in ENERGY_COLUMNS]),
            angular_velocity=traj.angular_velocity[i],
            angular_velocity_body=traj.angular_velocity_body[i],
            principal_axes=traj.principal_axes[i],
            angular_momentum=traj.params.angular_momentum,
            mass=traj.params.mass,
            temperature=float(traj.temperature[i]),
            thermal_energy=float(traj.thermal_energy[i]) if traj.params.adiabatic else None,
        )

    def is_finite(self) -> bool:
        """False if any published number would be NaN or infinite."""
        values = np.concatenate([self.quaternion, self.moments, self.inertia, self.energies,
                                 self.angular_velocity, self.angular_velocity_body, self.principal_axes.ravel(),
                                 self.temperature_values])
        return bool(np.isfinite(values).all()) and math.isfinite(self.t)

    @property
    def temperature_values(self) -> np.ndarray:
        """The ``~/temperature`` array: [T], or [T, ℰ] for an adiabatic body."""
        if self.thermal_energy is None:
            return np.array([self.temperature])
        return np.array([self.temperature, self.thermal_energy])


class MessageBuilder:
    """Builds the telemetry messages of a sample, reusing message objects.

    Each call updates the same message instances in place (publishers and
    the MCAP writer serialize at once), which keeps the 100 Hz loop cheap.
    """

    def __init__(self, frame_id: str = "world", body_frame_id: str = "body") -> None:
        self.frame_id = frame_id
        self.pose = PoseStamped()
        self.pose.header.frame_id = frame_id
        self.omega = Vector3Stamped()
        self.omega.header.frame_id = frame_id
        self.imu = Imu()
        self.imu.header.frame_id = body_frame_id
        diagonal = [IMU_VARIANCE, 0.0, 0.0, 0.0, IMU_VARIANCE, 0.0, 0.0, 0.0, IMU_VARIANCE]
        self.imu.orientation_covariance = diagonal
        self.imu.angular_velocity_covariance = diagonal
        self.imu.linear_acceleration_covariance = diagonal  # free fall: exactly zero acceleration
        box = Marker(ns="quasirigid_sim", id=0, type=Marker.CUBE, action=Marker.ADD)
        box.header.frame_id = frame_id
        box.color = ColorRGBA(r=0.8, g=0.8, b=0.8, a=0.6)
        arrows = [_arrow(1 + a, (1.0, 0.0, 0.0), 1.5, AXIS_RGBA[a], frame_id) for a in range(3)]
        arrows.append(_arrow(4, (0.0, 0.0, 1.0), 2.0, (1.0, 0.8, 0.0, 1.0), frame_id))
        self.markers = MarkerArray(markers=[box, *arrows])
        self.arrays = {topic.name: _labelled([0.0] * len(labels), labels, topic.name.removeprefix("~/"))
                       for topic, labels in ((PRINCIPAL_MOMENTS, MOMENT_LABELS), (INERTIA, INERTIA_LABELS),
                                             (ENERGY, ENERGY_LABELS))}
        name = TEMPERATURE.name.removeprefix("~/")
        # the layout names what the array holds: a bath's T, or an adiabatic body's T and ℰ
        self.temperatures = {labels: _labelled([0.0] * len(labels), labels, name)
                             for labels in (TEMPERATURE_LABELS, ADIABATIC_TEMPERATURE_LABELS)}

    def build(self, sample: Sample, with_markers: bool = True) -> dict[str, object]:
        """The message of every telemetry topic (not events) for one sample."""
        now = stamp(sample.t)
        w, x, y, z = (float(v) for v in sample.quaternion)
        orientation = Quaternion(x=x, y=y, z=z, w=w)
        self.pose.header.stamp = now
        self.pose.pose.orientation = orientation
        self.omega.header.stamp = now
        ox, oy, oz = (float(v) for v in sample.angular_velocity)
        self.omega.vector = Vector3(x=ox, y=oy, z=oz)
        self.imu.header.stamp = now
        self.imu.orientation = orientation
        gx, gy, gz = (float(v) for v in sample.angular_velocity_body)
        self.imu.angular_velocity = Vector3(x=gx, y=gy, z=gz)
        for topic, values in ((PRINCIPAL_MOMENTS, sample.moments), (INERTIA, sample.inertia),
                              (ENERGY, sample.energies)):
            self.arrays[topic.name].data = values.tolist()
        temperature = self.temperatures[TEMPERATURE_LABELS if sample.thermal_energy is None
                                        else ADIABATIC_TEMPERATURE_LABELS]
        temperature.data = sample.temperature_values.tolist()
        out = {
            ORIENTATION.name: orientation,
            POSE.name: self.pose,
            **self.arrays,
            TEMPERATURE.name: temperature,
            ANGULAR_VELOCITY.name: self.omega,
            IMU.name: self.imu,
            CLOCK.name: Clock(clock=now),
        }
        if with_markers:
            out[MARKERS.name] = self._update_markers(sample, now, orientation)
        return out

    def _update_markers(self, sample: Sample, now: Time, orientation: Quaternion) -> MarkerArray:
        box, *arrows = self.markers.markers
        for marker in self.markers.markers:
            marker.header.stamp = now
        box.pose.orientation = orientation
        sx, sy, sz = (float(v) for v in box_sides_of_moments(sample.moments, sample.mass))
        box.scale = Vector3(x=sx, y=sy, z=sz)
        directions = [*sample.principal_axes, unit_or_zero(sample.angular_momentum)]
        for marker, direction, length in zip(arrows, directions, (1.5, 1.5, 1.5, 2.0), strict=True):
            marker.points[1] = Point(x=float(direction[0] * length), y=float(direction[1] * length),
                                     z=float(direction[2] * length))
        return self.markers


def unit_or_zero(vector: np.ndarray) -> np.ndarray:
    """``vector`` / |vector|, or zeros for the zero vector (S = 0 at T > 0: the S arrow has no length)."""
    norm = float(np.linalg.norm(vector))
    return np.asarray(vector, dtype=float) / norm if norm > 0 else np.zeros(3)


def event_message(event: Event) -> String:
    """``~/events`` message: one JSON object."""
    return String(data=json.dumps(event.as_dict()))


def event_from_message(message: String) -> Event:
    """The event of an ``~/events`` message (the inverse of :func:`event_message`).

    ValueError (KeyError, JSONDecodeError) if it is not one of ours.
    """
    fields = json.loads(message.data)
    kind = EventKind(fields["event"])
    direction = {"+": 1, "-": -1}[fields["direction"]] if kind == EventKind.FLIP else 0
    return Event(kind, float(fields["time"]), direction=direction, reason=str(fields.get("reason", "")))


def event_text(event: Event) -> str:
    """An event for people (the node's log, rerun's text log), in the words of ``~/events``."""
    text = f"{event.kind.value} at t = {event.t:.3f}"
    if event.kind == EventKind.FLIP:
        text = f"{event.kind.value} of e2 ({'+' if event.direction > 0 else '-'}) at t = {event.t:.3f}"
    return f"{text}: {event.reason}" if event.reason else text

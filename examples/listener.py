"""Watch sim_node from your own node: energies once a second, and every event.

    ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST .venv/bin/python examples/listener.py
"""

import json

import rclpy
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from std_msgs.msg import Float64MultiArray, String


class Listener(Node):
    """Prints K_rot, K_dil, E_mech + E_dissipated and the flip / relaxed events."""

    def __init__(self) -> None:
        super().__init__("quasirigid_listener")
        self.last_print = 0.0
        self.create_subscription(Float64MultiArray, "/quasirigid_sim/energy", self.on_energy, 10)
        events_qos = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE,
                                durability=DurabilityPolicy.TRANSIENT_LOCAL)
        self.create_subscription(String, "/quasirigid_sim/events", self.on_event, events_qos)

    def on_energy(self, msg: Float64MultiArray) -> None:
        """Print the energies at most once a second."""
        now = self.get_clock().now().nanoseconds * 1e-9
        if now - self.last_print >= 1.0:
            k_rot, k_dil, v_el, e_mech, e_diss = msg.data
            self.get_logger().info(f"K_rot {k_rot:.5f}  K_dil {k_dil:.5f}  E_mech + E_diss {e_mech + e_diss:.9f}")
            self.last_print = now

    def on_event(self, msg: String) -> None:
        """Print every event."""
        self.get_logger().info(f"event: {json.loads(msg.data)}")


def main() -> None:
    """Spin the listener until Ctrl-C."""
    rclpy.init()
    node = Listener()
    try:
        rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        node.destroy_node()
        rclpy.try_shutdown()


if __name__ == "__main__":
    main()

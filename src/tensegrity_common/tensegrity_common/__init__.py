"""What every Tensegrity QD node shares (ROS-light: only rclpy)."""

from tensegrity_common.lockstep import (
    HELD_TOPIC,
    HOLD_TOPIC,
    IDLE_TOPIC,
    LOCKSTEP_QOS,
    REST_TOPIC,
    SCHEDULED_TOPIC,
    robot_topic,
)
from tensegrity_common.node_shell import (
    EXECUTOR_ENV,
    SPIN_STEP_S,
    SideSpinner,
    answer_coroutines,
    executor_kind,
    exit_now,
    helper_node,
    init_without_signal_handlers,
    install_stop_handlers,
    make_executor,
    relay_sim_clock,
    shutdown_executor,
    spin_until_stopped,
)
from tensegrity_common.polling import PolledSubscription

__all__ = [
    "EXECUTOR_ENV",
    "HELD_TOPIC",
    "HOLD_TOPIC",
    "IDLE_TOPIC",
    "LOCKSTEP_QOS",
    "REST_TOPIC",
    "SCHEDULED_TOPIC",
    "SPIN_STEP_S",
    "PolledSubscription",
    "SideSpinner",
    "answer_coroutines",
    "executor_kind",
    "exit_now",
    "helper_node",
    "init_without_signal_handlers",
    "install_stop_handlers",
    "make_executor",
    "relay_sim_clock",
    "robot_topic",
    "shutdown_executor",
    "spin_until_stopped",
]

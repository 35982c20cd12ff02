"""Replay node: plays a bag back onto its original topics with the recorded QoS.

Messages are published as recorded CDR bytes (no deserialisation) in log-time order, paced by their
recorded log times divided by ``rate`` (``rate`` 0 = as fast as possible; :mod:`sfc_bags.pacing`).
``/clock`` is part of the bag and replayed like every topic, so nodes with ``use_sim_time`` follow
the recorded simulated time; with ``clock_from_log_time`` a bag without /clock gets a /clock built from its log times.

Run:  replay_node --ros-args -p bag:=bags/reference -p rate:=10.0 -p topics:="['/sfc/plant/outlet']"
"""
from __future__ import annotations

import sys
import time

import rclpy
from rclpy.duration import Duration
from rclpy.exceptions import ParameterException
from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy

from sfc_contract.topics import CLOCK
from sfc_ros.params import declare_config
from sfc_ros.run import run_node
from sfc_ros.time import time_msg_from_ns

from .config import ReplayConfig
from .pacing import paced
from .reader import BagError, open_bag
from .rosutil import dict_to_qos, import_msg_type


class ReplayNode(Node):
    """Publishers for the bag's topics; :meth:`play` sends the messages. Parameters:
    :class:`sfc_bags.config.ReplayConfig`."""

    def __init__(self, **kwargs):
        super().__init__("sfc_replay", **kwargs)
        self.config = cfg = declare_config(self, ReplayConfig, last=True)
        bag = cfg.bag
        self.reader = open_bag(bag)
        if self.reader.truncated:
            self.get_logger().warning(f"{self.reader.path}: {self.reader.problem}")
        self.rate = cfg.rate
        wanted = list(cfg.topics)
        unknown = [t for t in wanted if t not in self.reader.topics]
        if unknown:
            raise ValueError(f"topics {unknown} are not in bag {self.reader.path} "
                             f"(it has {sorted(self.reader.topics)})")
        self.topics = wanted or sorted(self.reader.topics)
        start = self.reader.start_ns or 0
        so, eo = cfg.start_offset_s, cfg.end_offset_s
        self.start_ns = start + int(so * 1e9) if so > 0 else None
        self.end_ns = start + int(eo * 1e9) if eo >= 0 else None
        depth = cfg.queue_depth
        self.pubs = {}
        for name in self.topics:
            info = self.reader.topics[name]
            qos = dict_to_qos(info.offered_qos_profiles[0], depth) if info.offered_qos_profiles \
                else QoSProfile(depth=depth)
            self.pubs[name] = self.create_publisher(import_msg_type(info.type), name, qos)
        self.clock_pub = None
        if cfg.clock_from_log_time and CLOCK not in self.reader.topics:
            from rosgraph_msgs.msg import Clock
            self.clock_pub = self.create_publisher(Clock, CLOCK, QoSProfile(depth=10))
        self.wait_s = cfg.wait_for_subscribers_s
        self.published = 0

    def wait_for_subscribers(self) -> bool:
        deadline = time.monotonic() + self.wait_s
        while any(p.get_subscription_count() == 0 for p in self.pubs.values()):
            if time.monotonic() >= deadline:
                return False
            time.sleep(0.02)
        return True

    def play(self) -> int:
        if self.wait_s > 0 and not self.wait_for_subscribers():
            missing = [n for n, p in self.pubs.items() if p.get_subscription_count() == 0]
            self.get_logger().warning(f"no subscriber after {self.wait_s} s on {missing}; playing")
        if self.clock_pub is not None:
            from rosgraph_msgs.msg import Clock
        for m in paced(self.reader.messages(self.topics, self.start_ns, self.end_ns), self.rate):
            if not rclpy.ok():
                break
            if self.clock_pub is not None:
                self.clock_pub.publish(Clock(clock=time_msg_from_ns(m.log_time_ns)))
            self.pubs[m.topic].publish(m.data)
            self.published += 1
        for p in self.pubs.values():
            if p.qos_profile.reliability == ReliabilityPolicy.RELIABLE:
                p.wait_for_all_acked(Duration(seconds=5))
        return self.published


def _play(node: ReplayNode) -> None:
    n = node.play()
    print(f"sfc_replay: published {n} messages on {len(node.pubs)} topics", file=sys.stderr)


def main(args=None) -> int:
    errors = (BagError, ValueError, TypeError, LookupError, ParameterException)
    return run_node(ReplayNode, "sfc_replay", args, hard_exit=True, body=_play, error_prefix="",
                    config_errors=errors, run_errors=errors)


if __name__ == "__main__":
    sys.exit(main())

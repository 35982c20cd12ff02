"""QoS handling of recorder and replay (in-process rclpy objects, no graph needed)."""
from __future__ import annotations

import pytest

pytestmark = pytest.mark.ros


def test_subscription_qos_matches_every_publisher(ros_available):
    from rclpy.qos import DurabilityPolicy as D
    from rclpy.qos import QoSProfile
    from rclpy.qos import ReliabilityPolicy as R

    from sfc_bags.rosutil import subscription_qos
    rel_tl = QoSProfile(depth=1, reliability=R.RELIABLE, durability=D.TRANSIENT_LOCAL)
    rel_vol = QoSProfile(depth=1, reliability=R.RELIABLE, durability=D.VOLATILE)
    be_vol = QoSProfile(depth=1, reliability=R.BEST_EFFORT, durability=D.VOLATILE)
    q = subscription_qos([rel_tl], 500)
    assert (q.reliability, q.durability, q.depth) == (R.RELIABLE, D.TRANSIENT_LOCAL, 500)
    q = subscription_qos([rel_tl, rel_vol], 10)   # one volatile writer: a latched reader misses it
    assert (q.reliability, q.durability) == (R.RELIABLE, D.VOLATILE)
    q = subscription_qos([rel_vol, be_vol], 10)   # one best-effort writer: reliable would not match
    assert (q.reliability, q.durability) == (R.BEST_EFFORT, D.VOLATILE)
    # reliable readers keep all (a foreign writer's flood cannot evict a sample), best effort the last N
    from rclpy.qos import HistoryPolicy as H

    assert subscription_qos([rel_tl], 500, keep_all=True).history == H.KEEP_ALL        # the recorder's
    assert subscription_qos([rel_vol, be_vol], 10, keep_all=True).history == H.KEEP_LAST
    assert subscription_qos([rel_tl], 500).history == H.KEEP_LAST                     # the bridge's


def test_qos_dict_round_trip(ros_available):
    from rclpy.duration import Duration
    from rclpy.qos import DurabilityPolicy as D
    from rclpy.qos import QoSProfile
    from rclpy.qos import ReliabilityPolicy as R

    from sfc_bags.rosutil import dict_to_qos, qos_to_dict
    q = QoSProfile(depth=7, reliability=R.BEST_EFFORT, durability=D.TRANSIENT_LOCAL,
                   deadline=Duration(seconds=2, nanoseconds=5))
    d = qos_to_dict(q)
    assert d["reliability"] == "best_effort" and d["durability"] == "transient_local"
    assert d["depth"] == 7 and d["deadline"] == {"sec": 2, "nsec": 5}
    back = dict_to_qos(d, depth=100)
    assert back.reliability == R.BEST_EFFORT and back.durability == D.TRANSIENT_LOCAL
    assert back.depth == 100 and back.deadline.nanoseconds == 2_000_000_005
    # what graph introspection reports (unknown history, depth 0, infinite durations) replays as
    # keep-last with the replay depth and no deadline
    rec = {"history": "unknown", "depth": 0, "reliability": "reliable", "durability": "volatile",
           "deadline": {"sec": 9223372036, "nsec": 854775807},
           "lifespan": {"sec": 9223372036, "nsec": 854775807}, "liveliness": "automatic",
           "liveliness_lease_duration": {"sec": 9223372036, "nsec": 854775807},
           "avoid_ros_namespace_conventions": False}
    p = dict_to_qos(rec, depth=1000)
    assert p.reliability == R.RELIABLE and p.depth == 1000 and p.deadline.nanoseconds == 0

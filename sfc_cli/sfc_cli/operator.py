"""`sfc operator`: the operator's signed commands to a running plant (docs/authority.md).

    sfc operator mode manual --key operator.key [--domain-id N] [--operator-id sfc_operator]
    sfc operator mode controller --key operator.key

``mode`` sends one ModeRequest on /sfc/operator/mode_request, signed with the operator key
(sfc_contract.loop_auth, kind ModeRequest: the mode, a stamp of this wall clock and a sequence number
that only increases), as the node ``--operator-id`` (the plant's ``authority_operator``), and waits
for the plant's command authority report showing the new mode. The plant applies it only when the
tag verifies under its operator key, the sequence is new and the stamp within 30 s of its wall
clock; it logs the change (a WARN line naming the request's signer and sequence) and reports it on
/diagnostics (``last_mode_change``). The parameter service refuses every set, command_mode included.

Exit codes: 0 confirmed; 1 no plant on the domain, or no confirmation within ``--timeout`` (the
plant refused it: its ``sfc_plant: input authentication`` report says why); 2 a bad key file or
argument (one line).
"""
from __future__ import annotations

import argparse
import os
import sys
import time

from sfc_contract import argtypes


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="sfc operator", description=__doc__.splitlines()[0])
    sub = ap.add_subparsers(dest="command", required=True, metavar="COMMAND")
    m = sub.add_parser("mode", help="switch the plant's command_mode (operator-signed request)")
    m.add_argument("mode", choices=("controller", "manual"))
    m.add_argument("--key", required=True, help="the operator key file (hex, mode 0600): the plant's "
                   "authority_operator_key_file, or its authority_key_file when that is ''")
    m.add_argument("--operator-id", default="sfc_operator", help="the plant's authority_operator (node name)")
    m.add_argument("--domain-id", type=argtypes.domain_id, default=int(os.environ.get("ROS_DOMAIN_ID", "0") or 0),
                   help="ROS_DOMAIN_ID of the running graph (default $ROS_DOMAIN_ID)")
    m.add_argument("--timeout", type=argtypes.positive_float, default=30.0,
                   help="wall s to wait for the plant and its answer")
    return ap


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    from sfc_contract.authority import KeyFileError, load_key

    if not 0 <= args.domain_id <= 232:
        print(f"sfc operator: --domain-id {args.domain_id}: a ROS_DOMAIN_ID is 0 to 232", file=sys.stderr)
        return 2
    try:
        key = load_key(args.key)
    except KeyFileError as exc:
        print(f"sfc operator: {exc}", file=sys.stderr)
        return 2
    return send_mode(args.mode, key, args.operator_id, args.domain_id, args.timeout)


def send_mode(mode: str, key: bytes, operator_id: str, domain_id: int, timeout_s: float) -> int:
    import rclpy
    from diagnostic_msgs.msg import DiagnosticArray
    from rclpy.executors import SingleThreadedExecutor

    from sfc_contract import loop_auth as la
    from sfc_contract.topics import DIAGNOSTICS, MODE_REQUEST
    from sfc_interfaces.msg import ModeRequest
    from sfc_ros import topics

    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=domain_id)
    node = None
    try:
        node = rclpy.create_node(operator_id, context=ctx)
        pub = node.create_publisher(ModeRequest, MODE_REQUEST, topics.volatile(10))
        seen: dict = {}

        def on_diag(msg):
            for st in msg.status:
                if st.name == "sfc_plant: command authority":
                    seen["authority"] = {kv.key: kv.value for kv in st.values}
                elif st.name == "sfc_plant: input authentication":
                    kv = {kv.key: kv.value for kv in st.values}
                    refused = [v for k, v in kv.items() if k.startswith(f"last.{la.MODE_REQUEST}.")]
                    if refused:
                        seen["refused"] = refused[0]

        node.create_subscription(DiagnosticArray, DIAGNOSTICS, on_diag, topics.volatile(100))
        ex = SingleThreadedExecutor(context=ctx)
        ex.add_node(node)
        end = time.monotonic() + timeout_s
        while pub.get_subscription_count() < 1:
            if time.monotonic() > end:
                print(f"sfc operator: no plant subscribed to {MODE_REQUEST} on domain {domain_id} within "
                      f"{timeout_s:g} s", file=sys.stderr)
                return 1
            ex.spin_once(timeout_sec=0.05)
        signer = la.LoopSigner(key, operator_id)
        req = ModeRequest(mode=mode, step=0)
        now = time.time_ns()
        req.header.stamp.sec, req.header.stamp.nanosec = now // 1_000_000_000, now % 1_000_000_000
        sid, seq, tag = signer.sign(la.MODE_REQUEST, req)
        req.signer_id, req.signer_sequence, req.signer_tag = sid, seq, list(tag)
        seen.clear()
        pub.publish(req)
        marker = f"sequence {seq})"
        while time.monotonic() < end:
            ex.spin_once(timeout_sec=0.05)
            auth = seen.get("authority")
            if auth is not None and auth.get("command_mode") == mode and (
                    marker in auth.get("last_mode_change", "") or "refused" not in seen):
                change = auth.get("last_mode_change", "")
                print(f"sfc operator: command_mode {mode} confirmed by sfc_plant"
                      + (f" ({change})" if marker in change else " (it was already)"))
                return 0
            if "refused" in seen:
                print(f"sfc operator: the plant refused the request: {seen['refused']}", file=sys.stderr)
                return 1
        print(f"sfc operator: no confirmation of command_mode {mode} within {timeout_s:g} s (see the plant's "
              "'sfc_plant: input authentication' report)", file=sys.stderr)
        return 1
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown(context=ctx)


if __name__ == "__main__":
    sys.exit(main())

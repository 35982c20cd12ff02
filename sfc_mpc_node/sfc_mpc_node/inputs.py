"""The controllers' inputs, verified before use (docs/authority.md): one place for mpc_node and
open_loop_node, so that both read the NARX state and the feed the same way.

:func:`controller_inputs` builds the node's :class:`sfc_ros.input_auth.NodeAuth` from its
``authority_keyring_file`` (the estimator's key verifies the state, the plant's the feed) and the
two subscriptions: KEEP_ALL readers (a flood of forged samples from another writer cannot evict the
producer's), taken raw and checked from their CDR bytes, only verified samples deserialized and
handed to the callbacks. Without a key ring ('' , development) every sample is handed on.
"""
from __future__ import annotations

from typing import Callable, Optional, Tuple

from sfc_contract import loop_auth as la
from sfc_interfaces.msg import FeedCondition, NarxState
from sfc_ros import topics
from sfc_ros.input_auth import NodeAuth

# keep every sample: forged states / feeds from another writer are refused after verification and
# must not evict the producer's from the reader's history (docs/authority.md)
QOS_STATE = topics.volatile_keep_all()
QOS_FEED = topics.latched_keep_all()


def controller_inputs(node, cfg, on_state: Callable, on_feed: Callable, own_id: Optional[str] = la.MPC_ID,
                      batch: bool = True, state_later: bool = False) -> Tuple[NodeAuth, object]:
    """The NodeAuth of a controller node and its state subscription. ``cfg`` has
    ``authority_keyring_file``, ``authority_estimator_id`` and ``authority_plant_id``; ``own_id``:
    the signer id of what the node signs with its ring (the MPC's diagnostics; None: it signs
    nothing); ``batch``: the verified states of one take come as one list (the MPC answers the
    newest), else one by one; ``state_later``: the state subscription is left to the caller
    (:func:`subscribe_state`; the second value is then None)."""
    auth = NodeAuth(node, cfg.authority_keyring_file, own_id, sign=own_id is not None,
                    trusted={la.NARX_STATE: (topics.NARX_STATE, cfg.authority_estimator_id),
                             la.FEED: (topics.FEED, cfg.authority_plant_id)})
    sub = None if state_later else subscribe_state(auth, on_state, batch)
    auth.subscribe(FeedCondition, topics.FEED, on_feed, QOS_FEED, kind=la.FEED)
    return auth, sub


def subscribe_state(auth: NodeAuth, on_state: Callable, batch: bool = True):
    """The verified NARX state subscription of a controller (see :func:`controller_inputs`)."""
    return auth.subscribe(NarxState, topics.NARX_STATE, on_state, QOS_STATE, kind=la.NARX_STATE, batch=batch)

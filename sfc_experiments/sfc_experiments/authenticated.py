"""Only the authenticated samples of a bag: what the KPIs, the completeness check and the figures
of a run count when its key ring is known (docs/authority.md, "The bag").

The recorder keeps everything it receives, forged samples included: they are the evidence of an
attack. A rogue that publishes outlet samples with a lower d90 after the plant's genuine ones (or
diagnostics, states, applied setpoints) would otherwise also be what the analysis reads: the
outlet of a step is its last sample in the bag, so the rogue would decide the d90 violation KPI.
:class:`BagFilter` is a ``keep(topic, message)`` predicate for ``sfc_bags.analyze.load_tables``
that verifies each sample of a producer's topic as the consumers do (signer trusted for the
topic, tag over the canonical bytes, strictly increasing sequence; sfc_contract.loop_auth) and
keeps only those that verify, counting the others per topic. ``sfc run`` gives it the run's
``recorder.keyring`` (every producer's key, mode 0600, in the run's log directory); ``sfc analyze
--keyring FILE`` does the same for any bag. Topics that are not a producer's (e.g. /diagnostics,
/clock) pass unchanged.
"""
from __future__ import annotations

from collections import Counter
from typing import Dict, Optional, Tuple

from sfc_contract import loop_auth as la
from sfc_contract import topics

#: topic -> (loop_auth message kind, its producer's signer id)
SIGNED_TOPICS: Dict[str, Tuple[str, str]] = {
    topics.OUTLET: (la.OUTLET, la.PLANT_ID),
    topics.FEED: (la.FEED, la.PLANT_ID),
    topics.APPLIED_SETPOINT: (la.APPLIED, la.PLANT_ID),
    topics.NARX_STATE: (la.NARX_STATE, la.ESTIMATOR_ID),
    topics.MPC_DIAGNOSTICS: (la.MPC_DIAGNOSTICS, la.MPC_ID),
}


class BagFilter:
    """``keep(topic, message)``: True for a sample that verifies under ``ring`` (signer id -> key;
    topics whose producer has no key in it pass unverified) and for every other topic. Use one
    filter per pass over a bag (the sequences are tracked in reading order)."""

    def __init__(self, ring: Dict[str, bytes]):
        self.ring = dict(ring)
        self.topics = {t: kind for t, (kind, sid) in SIGNED_TOPICS.items() if sid in self.ring}
        self.verifier = la.InputVerifier(self.ring, {kind: SIGNED_TOPICS[t][1] for t, kind in self.topics.items()})
        self.refused: Counter = Counter()       # topic -> samples refused
        self.kept: Counter = Counter()          # topic -> samples verified and kept

    @classmethod
    def from_file(cls, keyring_file: str) -> "BagFilter":
        """From a key ring file (sfc_contract.loop_auth.load_keyring: KeyFileError naming the file)."""
        return cls(la.load_keyring(keyring_file))

    def __call__(self, topic: str, msg) -> bool:
        kind = self.topics.get(topic)
        if kind is None:
            return True
        if self.verifier.verify(kind, msg) is not None:
            self.refused[topic] += 1
            return False
        self.kept[topic] += 1
        return True

    def reasons(self) -> Dict[str, int]:
        """Refusals per '<kind> <reason>' (e.g. 'OutletMeasurement bad_tag')."""
        return {f"{k} {c}": n for (k, c), n in sorted(self.verifier.refused.items())}


def bag_filter(keyring_file: Optional[str]) -> Optional[BagFilter]:
    """A :class:`BagFilter` of ``keyring_file``, None for '' / None (the bag read as it is)."""
    return BagFilter.from_file(keyring_file) if keyring_file else None

"""Loss from sequence gaps: reordering is not loss, a real gap is."""

from __future__ import annotations

import pytest

from gcs.links.health import SequenceTracker

pytestmark = pytest.mark.unit


def test_reordered_packets_are_not_lost() -> None:
    t = SequenceTracker()
    for seq in (4, 6, 5, 7, 8):
        t.observe(1, 1, seq)
    s = t.totals()
    assert s.lost == 0 and s.received == 5


def test_a_gap_is_loss_and_wraps_at_256() -> None:
    t = SequenceTracker()
    for seq in (253, 254, 1, 2):  # 255 and 0 missing
        t.observe(1, 1, seq)
    s = t.totals()
    assert s.lost == 2 and s.received == 4 and s.duplicates == 0

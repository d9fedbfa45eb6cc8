"""formation/fault_streams.py: one owner of the fault streams for the bridge and the twin."""

from __future__ import annotations

import numpy as np
import pytest

from swarm.formation.fault_streams import LinkStream, link_rng
from swarm.formation.faults_config import LinkFaults

LINKS = {
    "iid": {"loss": {"kind": "iid", "p": 0.3}},
    "gilbert_elliott": {
        "loss": {"kind": "gilbert_elliott", "p": 0.1, "r": 0.3, "loss_good": 0.05},
        "duplicate": 0.2,
    },
    "normal_jitter": {"delay": {"ms": 40, "jitter_ms": 30}, "duplicate": 0.5},
    "uniform_jitter": {"delay": {"ms": 20, "jitter_ms": 20, "jitter": "uniform"}},
}


@pytest.mark.parametrize("name", list(LINKS))
def test_the_twins_bulk_fates_are_the_bridges_one_by_one(name):
    faults = LinkFaults.model_validate(LINKS[name])
    one = LinkStream(faults, link_rng(11, 2, "cmd"))
    many = LinkStream(faults, link_rng(11, 2, "cmd")).next_fates(500)
    fates = [one.next_fate() for _ in range(500)]
    assert np.array_equal(many.lost, [f.lost for f in fates])
    assert np.array_equal(many.delay_s, [f.delay_s for f in fates])
    assert np.array_equal(many.duplicate, [f.duplicate for f in fates])
    assert np.array_equal(many.duplicate_delay_s, [f.duplicate_delay_s for f in fates])
    assert len(set(fates)) > 1  # the link does something, and not always the same


def test_links_have_their_own_streams():
    a = LinkStream(LinkFaults(), link_rng(3, 1, "sense")).draw()
    assert a == LinkStream(LinkFaults(), link_rng(3, 1, "sense")).draw()
    assert a != LinkStream(LinkFaults(), link_rng(3, 1, "cmd")).draw()
    assert a != LinkStream(LinkFaults(), link_rng(3, 2, "sense")).draw()

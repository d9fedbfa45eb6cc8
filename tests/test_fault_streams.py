"""formation/fault_streams.py: one owner of the fault streams for the bridge and the twin."""

from __future__ import annotations

import numpy as np
import pytest

from swarm.formation.fault_streams import LinkStream, link_rng
from swarm.formation.faults_config import LinkFaults
from swarm.formation.stream_draws import rows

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


def _rejected_words(seed: int, count: int) -> tuple[int, int]:
    """How many of a stream's first words numpy's ziggurat rejects: (any, in the tail)."""
    from swarm.formation.ziggurat_tables import KI

    words = np.random.default_rng(seed).bit_generator.random_raw(count)
    idx = (words & np.uint64(0xFF)).astype(np.intp)
    rejected = ((words >> np.uint64(9)) & np.uint64(0xFFFFFFFFFFFFF)) >= np.array(
        KI, dtype=np.uint64
    )[idx]
    return int(rejected.sum()), int((rejected & (idx == 0)).sum())


def test_draws_at_once_are_numpys_own_bit_for_bit():
    # 300,000 normals pass every branch of numpy's ziggurat many times: one-word accepts,
    # rejections that read a uniform, and the tail beyond the last layer
    rejected, tail = _rejected_words(7, 300_000)
    assert rejected > 1000 and tail > 20
    ours, numpys = np.random.default_rng(7), np.random.default_rng(7)
    got = rows(ours, 300_000, 0, 1)[:, 0]
    assert np.array_equal(got.view(np.uint64), numpys.standard_normal(300_000).view(np.uint64))
    assert ours.bit_generator.state == numpys.bit_generator.state
    for u, z in ((5, 2), (1, 3), (3, 0)):  # rows of uniforms then normals, as a link draws
        ours, numpys = link_rng(5, 4, "sense"), link_rng(5, 4, "sense")
        got = rows(ours, 20_000, u, z)
        loop = [numpys.random(u).tolist() + numpys.standard_normal(z).tolist() for _ in got]
        assert np.array_equal(got.view(np.uint64), np.array(loop).view(np.uint64))
        assert ours.bit_generator.state == numpys.bit_generator.state


def test_a_stream_that_is_not_pcg64_is_left_to_the_loop():
    assert rows(np.random.Generator(np.random.MT19937(1)), 10, 5, 2) is None

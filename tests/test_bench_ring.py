"""The lockstep loop's floor (``rpgpe bench ros``): three rclpy processes in a ring."""

from __future__ import annotations

import os
from typing import Any

import numpy as np
from rpgpe_learner.benchmarks.ring import ring
from rpgpe_learner.ros.transport import choose_domain_id


def test_messages_go_round_the_ring_one_at_a_time_and_the_relays_end() -> None:
    domain, _ = choose_domain_id()
    relays: list[Any] = []
    before = dict(os.environ)
    per = ring(domain, cycles=200, warmup=20, relays_out=relays)
    assert dict(os.environ) == before  # nothing started later inherits the ring's settings
    assert per.shape == (200,) and np.all(per > 0)
    # three hops between processes: at least tens of microseconds each, on any machine
    assert np.median(per) > 30e-6
    assert len(relays) == 2 and all(p.poll() is not None for p in relays)

"""State ids for the transitions a collector emits: unique across the collectors of a run."""

from __future__ import annotations

import numpy as np


def id_base(seed) -> int:
    """A random 31-bit namespace drawn from the collector's seed, shifted above a 32-bit running count
    (so forests of several workers, and restarted actors with their new seeds, merge without clashes)."""
    ss = seed if isinstance(seed, np.random.SeedSequence) else np.random.SeedSequence(seed)
    return (int(ss.generate_state(1, np.uint32)[0]) >> 1) << 32

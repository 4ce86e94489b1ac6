"""The DMP a stored primitive describes: shared by the reproducing learner and the store's
rollout lookup, so the store needs the method's module, not the learner."""

from __future__ import annotations

import numpy as np

from methods.dmp.kulvicius import KulviciusDmp
from schemas.dmp import DmpPrimitiveData


def dmp_of(data: DmpPrimitiveData) -> KulviciusDmp:
    """The DMP a stored primitive describes."""
    return KulviciusDmp(slopes=np.asarray(data.slopes), offsets=np.asarray(data.offsets),
                        y0=np.asarray(data.y0), goal=np.asarray(data.goal), tau=data.tau_s)

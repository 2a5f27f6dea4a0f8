"""Test helper: a site's states as the controller core receives them."""

import numpy as np
from swarm_msgs_py.state_matrix import NO_LEADER, SiteStates

SECOND = 1_000_000_000


def states(site, ids, positions, velocities=None, stamp_s=10.0, leader_id=NO_LEADER):
    positions = np.asarray(positions, dtype=float).reshape(-1, 2)
    velocities = (np.zeros_like(positions) if velocities is None
                  else np.asarray(velocities, dtype=float).reshape(-1, 2))
    return SiteStates.from_columns(
        site=site, seq=0, stamp_ns=int(stamp_s * SECOND), frame_id='arena', ids=ids,
        x=positions[:, 0], y=positions[:, 1], vx=velocities[:, 0], vy=velocities[:, 1],
        theta=np.zeros(len(ids)), leader_id=leader_id)

"""Matrices for the tests, as arrays and serialized (CDR)."""

from __future__ import annotations

import numpy as np
from swarm_msgs_py import cdr
from swarm_msgs_py.state_matrix import NO_LEADER, SiteStates
from swarm_viz.scene import Swarm


def site_states(site, ids, xy, theta, stamp_ns, leader_id=NO_LEADER, seq=0, frame_id='arena'):
    xy = np.asarray(xy, dtype=float)
    return SiteStates.from_columns(
        site=site, seq=seq, stamp_ns=stamp_ns, frame_id=frame_id, ids=ids, x=xy[:, 0],
        y=xy[:, 1], vx=np.zeros(len(ids)), vy=np.zeros(len(ids)), theta=theta,
        leader_id=leader_id)


def matrix_bytes(*args, **kwargs):
    return cdr.serialize(site_states(*args, **kwargs))


def swarm(site, ids, xy, theta, stamp_ns, leader_id=NO_LEADER, frame_id='arena'):
    return Swarm(site=site, frame_id=frame_id, stamp_ns=stamp_ns, leader_id=leader_id,
                 ids=list(ids), x=[p[0] for p in xy], y=[p[1] for p in xy], theta=list(theta))

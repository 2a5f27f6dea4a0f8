"""Test helpers: StateMatrix and other messages built with the rosbags typestore, bags written."""

from __future__ import annotations

import pathlib
from typing import Any

import numpy as np
from swarm_experiments.bag import BagWriter, build_typestore, installed_msg_dirs, TopicQos
from swarm_msgs_py.link_log import DelayRecord, LinkCsvLog

TYPESTORE = build_typestore(installed_msg_dirs())
T = TYPESTORE.types


def stamp(ns: int) -> Any:
    sec, nanosec = divmod(ns, 1_000_000_000)
    return T['builtin_interfaces/msg/Time'](sec=sec, nanosec=nanosec)


def header(ns: int) -> Any:
    return T['std_msgs/msg/Header'](stamp=stamp(ns), frame_id='arena')


def state_matrix(site: str, seq: int, ns: int, ids: list[int], xy: Any, vxy: Any,
                 leader_id: int = -1) -> Any:
    xy = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
    vxy = np.asarray(vxy, dtype=np.float64).reshape(-1, 2)
    return T['swarm_msgs/msg/StateMatrix'](
        header=header(ns), site=site, seq=seq, leader_id=leader_id,
        ids=np.asarray(ids, dtype=np.int32), x=xy[:, 0].copy(), y=xy[:, 1].copy(),
        vx=vxy[:, 0].copy(), vy=vxy[:, 1].copy(), theta=np.zeros(len(ids)))


def path_msg(points: Any, ns: int = 0) -> Any:
    poses = []
    for x, y in points:
        position = T['geometry_msgs/msg/Point'](x=float(x), y=float(y), z=0.0)
        orientation = T['geometry_msgs/msg/Quaternion'](x=0.0, y=0.0, z=0.0, w=1.0)
        pose = T['geometry_msgs/msg/Pose'](position=position, orientation=orientation)
        poses.append(T['geometry_msgs/msg/PoseStamped'](header=header(ns), pose=pose))
    return T['nav_msgs/msg/Path'](header=header(ns), poses=poses)


def link_stats(site: str, peer: str, sent: int, received: int, lost: int = 0) -> Any:
    return T['swarm_msgs/msg/LinkStats'](
        header=header(0), site=site, peer=peer, connected=True, sent=sent, received=received,
        lost=lost, duplicates=0, reordered=0, dropped_overflow=0, connects=1,
        delay_last=0.001, delay_mean=0.001, delay_p50=0.001, delay_p95=0.002,
        delay_max=0.003, rtt=0.002, clock_offset=0.0)


def command_array(site: str, ns: int, ids: list[int]) -> Any:
    """Commands stamped ``ns`` for robots ``ids`` (all at rest)."""
    commands = [T['swarm_msgs/msg/RobotCommand'](id=robot_id, vx=0.0, vy=0.0, speed=0.0,
                                                 heading=0.0)
                for robot_id in ids]
    return T['swarm_msgs/msg/CommandArray'](header=header(ns), site=site, commands=commands)


TYPES = {'states': 'swarm_msgs/msg/StateMatrix', 'remote/states': 'swarm_msgs/msg/StateMatrix',
         'leader/path': 'nav_msgs/msg/Path', 'bridge/link_stats': 'swarm_msgs/msg/LinkStats',
         'fleet_sim/contacts': 'diagnostic_msgs/msg/DiagnosticArray',
         'commands': 'swarm_msgs/msg/CommandArray',
         'commands_desired': 'swarm_msgs/msg/CommandArray'}


def write_bag(path: pathlib.Path, site: str, messages: list[tuple[str, int, Any]]) -> None:
    """Write ``(relative topic, log time ns, message)`` into a bag of ``site``."""
    def msgtype(topic: str) -> str:  # remote/<peer>/states: one topic per peer
        return TYPES['remote/states' if topic.startswith('remote/') else topic]

    with BagWriter(path, TYPESTORE) as bag:
        for topic in dict.fromkeys(t for t, _, _ in messages):
            bag.add_topic(f'/{site}/{topic}', msgtype(topic), [TopicQos()])
        for topic, ns, msg in messages:
            bag.write(f'/{site}/{topic}', ns,
                      TYPESTORE.serialize_cdr(msg, msgtype(topic)).tobytes())


def write_link(path: pathlib.Path, rows: list[tuple[int, int, float]]) -> None:
    """Write a delay log as the bridge does: ``(seq, recv_ns, delay_s)`` per matrix."""
    log = LinkCsvLog(path)
    for seq, recv, delay in rows:
        log.write(DelayRecord(seq=seq, send_ns=recv - int(delay * 1e9), recv_ns=recv,
                              stamp_ns=recv, delay_s=delay, publish_delay_s=0.0001,
                              rtt_s=0.002, clock_offset_s=0.0, connected_epoch=1))
    log.close()

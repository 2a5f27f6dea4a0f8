"""``swarm_viz.scene`` dicts to foxglove-sdk messages (``foxglove.messages``), one to one.

Pure module: foxglove-sdk, no rclpy. The SDK's message classes are immutable and encode to
the ``foxglove.SceneUpdate`` protobuf in native code; this module only builds them. Sizes and
colours shared by many primitives (every robot of a site has the same) are built once per
update.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from foxglove.messages import (ArrowPrimitive, Color, CubePrimitive, CylinderPrimitive,
                               KeyValuePair, LinePrimitive, LinePrimitiveLineType, Point3, Pose,
                               Quaternion, SceneEntity, SceneEntityDeletion,
                               SceneEntityDeletionType, SceneUpdate, SpherePrimitive,
                               TextPrimitive, Timestamp, Vector3)

# The schema's enum numbers (as in swarm_viz.scene) to the SDK's enum members.
_LINE_TYPES = {0: LinePrimitiveLineType.LineStrip, 1: LinePrimitiveLineType.LineLoop,
               2: LinePrimitiveLineType.LineList}
_DELETION_TYPES = {0: SceneEntityDeletionType.MatchingId, 1: SceneEntityDeletionType.All}

Dict = Mapping[str, Any]


def scene_update(update: Dict) -> SceneUpdate:
    """Return the SDK message of a scene update dict (``deletions``, ``entities``)."""
    return _Encoder().update(update)


class _Encoder:
    """Builds one update; remembers the colours and sizes it has built (by dict identity)."""

    def __init__(self) -> None:
        self._colours: dict[int, Color] = {}
        self._vectors: dict[int, Vector3] = {}

    def update(self, update: Dict) -> SceneUpdate:
        return SceneUpdate(
            deletions=[SceneEntityDeletion(timestamp=_time(d['timestamp']),
                                           type=_DELETION_TYPES[d['type']], id=d['id'])
                       for d in update['deletions']],
            entities=[self.entity(e) for e in update['entities']])

    def entity(self, e: Dict) -> SceneEntity:
        return SceneEntity(
            timestamp=_time(e['timestamp']), frame_id=e['frame_id'], id=e['id'],
            metadata=[KeyValuePair(key=kv['key'], value=kv['value'])
                      for kv in e.get('metadata', ())],
            arrows=[self.arrow(a) for a in e.get('arrows', ())],
            cubes=[CubePrimitive(pose=_pose(c['pose']), size=self.vector(c['size']),
                                 color=self.colour(c['color'])) for c in e.get('cubes', ())],
            cylinders=[CylinderPrimitive(pose=_pose(c['pose']), size=self.vector(c['size']),
                                         bottom_scale=c['bottom_scale'],
                                         top_scale=c['top_scale'],
                                         color=self.colour(c['color']))
                       for c in e.get('cylinders', ())],
            spheres=[SpherePrimitive(pose=_pose(s['pose']), size=self.vector(s['size']),
                                     color=self.colour(s['color']))
                     for s in e.get('spheres', ())],
            lines=[self.line(line) for line in e.get('lines', ())],
            texts=[TextPrimitive(pose=_pose(t['pose']), billboard=t['billboard'],
                                 font_size=t['font_size'],
                                 scale_invariant=t['scale_invariant'],
                                 color=self.colour(t['color']), text=t['text'])
                   for t in e.get('texts', ())])

    def arrow(self, a: Dict) -> ArrowPrimitive:
        return ArrowPrimitive(pose=_pose(a['pose']), shaft_length=a['shaft_length'],
                              shaft_diameter=a['shaft_diameter'],
                              head_length=a['head_length'], head_diameter=a['head_diameter'],
                              color=self.colour(a['color']))

    def line(self, line: Dict) -> LinePrimitive:
        return LinePrimitive(type=_LINE_TYPES[line['type']], pose=_pose(line['pose']),
                             thickness=line['thickness'],
                             scale_invariant=line['scale_invariant'],
                             points=[Point3(x=p['x'], y=p['y'], z=p['z'])
                                     for p in line['points']],
                             color=self.colour(line['color']))

    def colour(self, c: Dict) -> Color:
        built = self._colours.get(id(c))
        if built is None:
            built = self._colours[id(c)] = Color(r=c['r'], g=c['g'], b=c['b'], a=c['a'])
        return built

    def vector(self, v: Dict) -> Vector3:
        built = self._vectors.get(id(v))
        if built is None:
            built = self._vectors[id(v)] = Vector3(x=v['x'], y=v['y'], z=v['z'])
        return built


def _time(t: Dict) -> Timestamp:
    return Timestamp(t['sec'], t['nsec'])


def _pose(p: Dict) -> Pose:
    position, orientation = p['position'], p['orientation']
    return Pose(position=Vector3(x=position['x'], y=position['y'], z=position['z']),
                orientation=Quaternion(x=orientation['x'], y=orientation['y'],
                                       z=orientation['z'], w=orientation['w']))

"""Synthetic recordings with ground truth, shared by the pipeline, offline and node tests."""

from __future__ import annotations

from dataclasses import dataclass
import math

import numpy as np
from overhead_tracker.arena import Arena
from overhead_tracker.synthetic import (CircleFleet, Effects, GroundTruth, PinholeView,
                                        reference_poses, robot_tag_poses, SceneRenderer,
                                        TagPose)


@dataclass
class Recording:
    frames: list[np.ndarray]
    truths: list[GroundTruth]
    stamps_ns: list[int]
    renderer: SceneRenderer


def record(arena: Arena, view: PinholeView, truth_at, count: int, fps: float,
           effects: Effects | None = None, effects_at=None, seed: int = 0) -> Recording:
    renderer = SceneRenderer(view, arena.dictionary)
    rng = np.random.default_rng(seed)
    frames, truths, stamps = [], [], []
    for k in range(count):
        t = k / fps
        truth = truth_at(t)
        tags = reference_poses(arena) + robot_tag_poses(
            arena, truth.ids, truth.positions[:, 0], truth.positions[:, 1], truth.theta)
        frame_effects = effects_at(k, renderer, tags) if effects_at else effects
        frames.append(renderer.render(tags, frame_effects or Effects(), rng))
        truths.append(truth)
        stamps.append(int(round(t * 1e9)))
    return Recording(frames, truths, stamps, renderer)


def circle_fleet(count: int = 20, seed: int = 3) -> CircleFleet:
    return CircleFleet(count, (2.0, 1.5), seed=seed)


def scattered_tags(count: int = 20, seed: int = 0, speed: float = 0.0) -> list[TagPose]:
    """Tags 0.12 m apart at least over a 2 x 1.5 m floor; with a speed, each moves ahead."""
    rng = np.random.default_rng(seed)
    points: list[np.ndarray] = []
    while len(points) < count:
        p = rng.uniform([0.15, 0.15], [1.85, 1.35])
        if all(np.hypot(*(p - q)) > 0.12 for q in points):
            points.append(p)
    tags = []
    for i, p in enumerate(points):
        theta = float(rng.uniform(-math.pi, math.pi))
        tags.append(TagPose(i, float(p[0]), float(p[1]), theta, 0.04,
                            vx=speed * math.cos(theta), vy=speed * math.sin(theta)))
    return tags

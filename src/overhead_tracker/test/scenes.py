"""Synthetic recordings with ground truth, shared by the pipeline, offline and node tests."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from overhead_tracker.arena import Arena
from overhead_tracker.synthetic import (CircleFleet, Effects, GroundTruth, PinholeView,
                                        reference_poses, robot_tag_poses, SceneRenderer)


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

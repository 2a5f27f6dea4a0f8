"""The node's parameter values as the core's settings, and the checks between them."""

from __future__ import annotations

import re

from overhead_tracker.capture import CameraSettings
from overhead_tracker.filtering import FilterSettings
from overhead_tracker.measurement import MeasurementSettings
from overhead_tracker.settings import (camera_settings, filter_settings, pipeline_settings,
                                       relation_problem)
import pytest

LIVE = {'recalibrate_period_s': 0.0, 'fusion_window_s': 0.01, 'lost_timeout_s': 0.5}


@pytest.mark.parametrize('change, problem', [
    ({}, None),
    ({'recalibrate_period_s': 1.0}, None),
    ({'recalibrate_period_s': 0.2}, 'at least 1 s'),
    ({'fusion_window_s': 0.5}, r'fusion_window_s \(0.5\) must be shorter than lost_timeout_s'),
    ({'lost_timeout_s': 0.01}, 'must be shorter than lost_timeout_s'),
])
def test_relations_between_live_parameters_are_checked(change, problem):
    found = relation_problem({**LIVE, **change})
    if problem is None:
        assert found is None
    else:
        assert found is not None and re.search(problem, found), found


def test_parameter_values_make_the_settings_of_each_part():
    values = {'acceleration_psd': 0.3, 'motion_model': 'constant_acceleration',
              'jerk_psd': 4.0, 'angular_acceleration_psd': 10.0, 'lost_timeout_s': 0.7,
              'reset_distance_m': 0.2, 'corner_sigma_px': 0.3, 'border_feather_px': 0.0,
              'calibration_frames': 7, 'min_reference_tags': 3}
    settings = pipeline_settings(values)
    assert settings.filtering == filter_settings(values) == FilterSettings(
        acceleration_psd=0.3, motion_model='constant_acceleration', jerk_psd=4.0,
        angular_acceleration_psd=10.0, lost_timeout_s=0.7, reset_distance_m=0.2)
    assert settings.measurement == MeasurementSettings(corner_sigma_px=0.3,
                                                       border_feather_px=0.0)
    assert (settings.calibration_frames, settings.min_reference_tags) == (7, 3)
    camera = camera_settings({'source': 'synthetic', 'fps': 15.0, 'width': 960, 'height': 540,
                              'loop': True, 'latency_s': 0.02,
                              'synthetic.region': [0.0, 0.0, 1.2, 1.5],
                              'synthetic.tilt_deg': 5.0, 'synthetic.blur_sigma_px': 0.5,
                              'synthetic.noise_sigma': 1.0, 'synthetic.seed': 4})
    assert camera == CameraSettings(source='synthetic', fps=15.0, width=960, height=540,
                                    loop=True, latency_s=0.02, region=(0.0, 0.0, 1.2, 1.5),
                                    tilt_deg=5.0, blur_sigma_px=0.5, noise_sigma=1.0, seed=4)

"""The tracker node's parameter values as the core's settings, and the checks between them.

Pure module. Each function takes the values by parameter name (a mapping, as
``node_kit.declare`` returns them, or a plain dict) and returns the settings object of one
part of the core.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from overhead_tracker.capture import CameraSettings
from overhead_tracker.filtering import FilterSettings
from overhead_tracker.measurement import MeasurementSettings
from overhead_tracker.pipeline import PipelineSettings

# The live parameters each settings object is made of (a change rebuilds it).
FILTER_PARAMETERS = frozenset({'lost_timeout_s', 'reset_distance_m', 'acceleration_psd',
                               'jerk_psd', 'angular_acceleration_psd'})
MEASUREMENT_PARAMETERS = frozenset({'corner_sigma_px', 'border_feather_px'})


def relation_problem(values: Mapping[str, Any]) -> str | None:
    """Return what is wrong between the values of live parameters, or None.

    Ranges are in the descriptors; this checks what one range cannot say. Needs
    ``recalibrate_period_s``, ``fusion_window_s`` and ``lost_timeout_s``.
    """
    period = values['recalibrate_period_s']
    if 0.0 < period < 1.0:
        return ('recalibrate_period_s must be 0 (off) or at least 1 s: it averages '
                'calibration_frames frames each time')
    window, timeout = values['fusion_window_s'], values['lost_timeout_s']
    if window >= timeout:
        return f'fusion_window_s ({window}) must be shorter than lost_timeout_s ({timeout})'
    return None


def camera_settings(values: Mapping[str, Any]) -> CameraSettings:
    """Return one camera's settings from its ``camera.<name>.*`` values (names without prefix)."""
    return CameraSettings(
        source=str(values['source']), fps=float(values['fps']), width=int(values['width']),
        height=int(values['height']), loop=bool(values['loop']),
        latency_s=float(values['latency_s']),
        region=tuple(float(v) for v in values['synthetic.region']),
        tilt_deg=float(values['synthetic.tilt_deg']),
        blur_sigma_px=float(values['synthetic.blur_sigma_px']),
        noise_sigma=float(values['synthetic.noise_sigma']), seed=int(values['synthetic.seed']))


def filter_settings(values: Mapping[str, Any]) -> FilterSettings:
    """Return the filter settings (the ``FILTER_PARAMETERS`` and ``motion_model``)."""
    return FilterSettings(
        acceleration_psd=float(values['acceleration_psd']),
        motion_model=str(values['motion_model']), jerk_psd=float(values['jerk_psd']),
        angular_acceleration_psd=float(values['angular_acceleration_psd']),
        lost_timeout_s=float(values['lost_timeout_s']),
        reset_distance_m=float(values['reset_distance_m']))


def measurement_settings(values: Mapping[str, Any]) -> MeasurementSettings:
    """Return the measurement noise model (the ``MEASUREMENT_PARAMETERS``)."""
    return MeasurementSettings(corner_sigma_px=float(values['corner_sigma_px']),
                               border_feather_px=float(values['border_feather_px']))


def pipeline_settings(values: Mapping[str, Any]) -> PipelineSettings:
    """Return the pipeline's settings: measurement, filter and calibration parameters."""
    return PipelineSettings(measurement=measurement_settings(values),
                            filtering=filter_settings(values),
                            calibration_frames=int(values['calibration_frames']),
                            min_reference_tags=int(values['min_reference_tags']))

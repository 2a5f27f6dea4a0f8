# Default parameters of overhead_tracker/tracker (see src/overhead_tracker/README.md).
/**:
  ros__parameters:
    site: ucla
    leader_id: -1
    arena_file: ''            # empty: share/overhead_tracker/config/arena_example.yaml
    calibration_file: ''      # empty: calibrate from the reference tags at start
    save_calibration: false
    cameras: [top]
    camera:
      top:
        source: /dev/video0   # device, stream URL, video file, image folder or 'synthetic'
        fps: 30.0
        width: 1280
        height: 720
        loop: false
        latency_s: 0.0        # exposure to delivery, subtracted from live stamps
    dictionary: ''            # empty: the arena file's
    refine: edge
    threshold_windows: [5, 15]   # [5] alone: faster, slightly fewer tags in poor light
    lost_timeout_s: 0.5
    reset_distance_m: 0.15
    motion_model: constant_velocity   # or constant_acceleration (less lag when turning)
    acceleration_psd: 0.2
    jerk_psd: 5.0
    angular_acceleration_psd: 20.0
    corner_sigma_px: 0.2
    border_feather_px: 60.0
    calibration_frames: 10
    min_reference_tags: 2
    recalibrate_period_s: 0.0
    fusion_window_s: 0.01
    camera_retry_s: 2.0
    publish_detections: true
    num_threads: 1

"""overhead_tracker: overhead cameras to arena poses and velocities of every robot."""

# Synthetic states of one site (tests, benchmark, demos).
/**/state_source:
  ros__parameters:
    site: ucla
    robots: 10
    rate_hz: 50.0

# Synthetic states of one site (tests, benchmark, a lab checking its link without robots).
/**/state_source:
  ros__parameters:
    site: ucla
    robots: 10
    rate_hz: 50.0

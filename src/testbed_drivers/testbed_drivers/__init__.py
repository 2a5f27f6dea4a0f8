"""testbed_drivers: drivers for UCLA micro-cars, Khepera III robots and fake robots."""

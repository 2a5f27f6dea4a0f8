"""swarm_bridge: the site-to-site link over TLS/TCP, with every delay recorded."""

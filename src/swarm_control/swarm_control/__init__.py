"""swarm_control: the swarm model, leader paths, the controller node, the offline simulator."""

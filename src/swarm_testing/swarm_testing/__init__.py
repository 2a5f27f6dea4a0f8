"""swarmnet's test tools: ROS domains per run, node-test helpers, network impairment.

Test tools: of the product, only the experiment runner's netem experiments import it at run
time (they emulate internet paths with its impairment relay).
"""

from swarm_testing.domains import DomainLease
from swarm_testing.errors import ImpairError, TestingError
from swarm_testing.waiting import wait_for

__all__ = ['DomainLease', 'ImpairError', 'TestingError', 'wait_for']

"""swarmnet's test tools: ROS domains per run, node-test helpers, network impairment.

Test-only: nothing of the product imports this package, but the experiment runner's netem
experiments, which emulate internet paths with its impairment relay.
"""

from swarm_testing.domains import DomainLease
from swarm_testing.errors import ImpairError, TestingError
from swarm_testing.waiting import wait_for

__all__ = ['DomainLease', 'ImpairError', 'TestingError', 'wait_for']

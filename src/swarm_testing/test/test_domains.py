import os
import subprocess
import sys

import pytest
from swarm_testing.domains import DomainLease
from swarm_testing.errors import TestingError


@pytest.fixture
def small_pool(tmp_path, monkeypatch):
    monkeypatch.setenv('SWARMNET_TEST_DOMAINS', '200-203')
    monkeypatch.setenv('SWARMNET_TEST_DOMAIN_LOCKS', str(tmp_path))
    return tmp_path


def test_leases_never_share_an_id_until_released(small_pool):
    first, second = DomainLease(2), DomainLease(2)
    assert set(first.ids).isdisjoint(second.ids)
    assert sorted(first.ids + second.ids) == [200, 201, 202, 203]
    with pytest.raises(TestingError, match='no 1 free consecutive ROS domains in 200-203'):
        DomainLease(1)
    first.close()
    third = DomainLease(2)
    assert third.ids == first.ids
    second.close()
    third.close()


def test_ids_of_a_lease_are_consecutive_and_env_names_them(small_pool):
    with DomainLease(3) as lease:
        assert lease.ids in ((200, 201, 202), (201, 202, 203))
        assert lease.env(2)['ROS_DOMAIN_ID'] == str(lease.ids[2])


def test_another_process_cannot_take_a_held_id(small_pool):
    holder = DomainLease(4)
    probe = ('from swarm_testing.domains import DomainLease\n'
             'try:\n    DomainLease(1)\nexcept Exception as error:\n    print(error)\n')
    result = subprocess.run([sys.executable, '-c', probe], capture_output=True, text=True,
                            timeout=60, env=dict(os.environ))
    assert 'no 1 free consecutive ROS domains' in result.stdout
    holder.close()


@pytest.mark.parametrize('pool', ['5', '10-', '200-300', '9-3'])
def test_a_malformed_pool_is_named(monkeypatch, pool):
    monkeypatch.setenv('SWARMNET_TEST_DOMAINS', pool)
    with pytest.raises(TestingError, match='SWARMNET_TEST_DOMAINS'):
        DomainLease(1)


def test_the_fixtures_lease_distinct_domains(ros_domain, ros_domains):
    pair = ros_domains(2)
    assert ros_domain not in pair.ids
    assert pair.ids[1] == pair.ids[0] + 1

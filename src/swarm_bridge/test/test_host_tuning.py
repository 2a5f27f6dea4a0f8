"""host_tuning: the PM QoS request (stand-in file, real device) and SCHED_FIFO scheduling."""

from __future__ import annotations

import os
import struct
import threading

import pytest
from swarm_bridge import host_tuning
from swarm_bridge.errors import HostTuningError
from swarm_bridge.host_tuning import CpuLatencyRequest, current_latency_us, FifoScheduling


def test_request_writes_one_native_int32_and_holds_until_release(tmp_path):
    device = tmp_path / 'cpu_dma_latency'
    device.write_bytes(b'')
    request = CpuLatencyRequest(25, str(device))
    assert request.held
    assert struct.unpack('=i', device.read_bytes()) == (25,)
    request.release()
    request.release()  # Idempotent.
    assert not request.held


def test_context_manager_releases(tmp_path):
    device = tmp_path / 'cpu_dma_latency'
    device.write_bytes(b'')
    with CpuLatencyRequest(0, str(device)) as request:
        assert request.held
    assert not request.held


@pytest.mark.parametrize('latency, message', [
    (-1, r'outside 0\.\.2000000000'),
    (2_000_000_001, 'outside'),
    (1.5, 'integer'),
    (True, 'integer'),
])
def test_bad_latencies_are_refused(tmp_path, latency, message):
    with pytest.raises(HostTuningError, match=message):
        CpuLatencyRequest(latency, str(tmp_path / 'unused'))


def test_a_missing_device_is_named(tmp_path):
    missing = tmp_path / 'no' / 'cpu_dma_latency'
    with pytest.raises(HostTuningError, match=f'{missing}: No such file'):
        CpuLatencyRequest(0, str(missing))
    with pytest.raises(HostTuningError, match=f'{missing}: No such file'):
        current_latency_us(str(missing))


def test_permission_denied_says_what_is_needed(monkeypatch):
    def refuse(path, flags):
        raise PermissionError(13, 'Permission denied', path)

    monkeypatch.setattr(host_tuning.os, 'open', refuse)
    with pytest.raises(HostTuningError, match='permission denied .*root.*udev'):
        CpuLatencyRequest(0)


def test_a_short_read_is_an_error(tmp_path):
    device = tmp_path / 'cpu_dma_latency'
    device.write_bytes(b'\x01\x02')
    with pytest.raises(HostTuningError, match='read 2 bytes, expected 4'):
        current_latency_us(str(device))


@pytest.mark.root('the PM QoS device /dev/cpu_dma_latency')
def test_the_kernel_applies_the_request_while_it_is_held():
    before = current_latency_us()
    with CpuLatencyRequest(7):
        assert current_latency_us() <= 7  # The strictest request of all holders wins.
    assert current_latency_us() == before


def policy_of_this_thread() -> tuple[int, int]:
    return os.sched_getscheduler(0), os.sched_getparam(0).sched_priority


@pytest.mark.root('CAP_SYS_NICE for SCHED_FIFO')
def test_fifo_scheduling_covers_every_thread_and_new_ones_until_release():
    before = policy_of_this_thread()
    seen = {}
    release = threading.Event()

    def record(name, wait):
        seen[name] = policy_of_this_thread()
        if wait:
            release.wait(10)

    earlier = threading.Thread(target=record, args=('earlier', True))
    earlier.start()
    try:
        with FifoScheduling(7) as scheduling:
            assert scheduling.held
            assert policy_of_this_thread() == (os.SCHED_FIFO, 7)
            later = threading.Thread(target=record, args=('later', False))
            later.start()
            later.join(5)
            assert seen['later'] == (os.SCHED_FIFO, 7)  # Inherited.
            assert os.sched_getscheduler(earlier.native_id) == os.SCHED_FIFO  # Switched.
        assert not scheduling.held
        assert policy_of_this_thread() == before
        assert os.sched_getscheduler(earlier.native_id) == before[0]
    finally:
        release.set()
        earlier.join(5)


@pytest.mark.parametrize('priority, message', [
    (0, r'outside 1\.\.99'), (100, 'outside'), (2.0, 'integer'), (False, 'integer')])
def test_bad_priorities_are_refused(priority, message):
    with pytest.raises(HostTuningError, match=message):
        FifoScheduling(priority)


def test_fifo_permission_denied_says_what_is_needed_and_changes_nothing(monkeypatch):
    before = policy_of_this_thread()
    calls = []

    def refuse(tid, policy, param):
        calls.append(policy)
        if policy == os.SCHED_FIFO:
            raise PermissionError(1, 'Operation not permitted')

    monkeypatch.setattr(host_tuning.os, 'sched_setscheduler', refuse)
    with pytest.raises(HostTuningError, match='permission denied .*CAP_SYS_NICE.*rtprio'):
        FifoScheduling(10)
    assert calls[-1] == before[0]  # Put back.

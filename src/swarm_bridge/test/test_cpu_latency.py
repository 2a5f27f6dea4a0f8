"""cpu_latency: the PM QoS request, on a stand-in file and on the real device when permitted."""

from __future__ import annotations

import struct

import pytest
from swarm_bridge import cpu_latency
from swarm_bridge.cpu_latency import CpuLatencyError, CpuLatencyRequest, current_latency_us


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
    with pytest.raises(CpuLatencyError, match=message):
        CpuLatencyRequest(latency, str(tmp_path / 'unused'))


def test_a_missing_device_is_named(tmp_path):
    missing = tmp_path / 'no' / 'cpu_dma_latency'
    with pytest.raises(CpuLatencyError, match=f'{missing}: No such file'):
        CpuLatencyRequest(0, str(missing))
    with pytest.raises(CpuLatencyError, match=f'{missing}: No such file'):
        current_latency_us(str(missing))


def test_permission_denied_says_what_is_needed(monkeypatch):
    def refuse(path, flags):
        raise PermissionError(13, 'Permission denied', path)

    monkeypatch.setattr(cpu_latency.os, 'open', refuse)
    with pytest.raises(CpuLatencyError, match='permission denied .*root.*udev'):
        CpuLatencyRequest(0)


def test_a_short_read_is_an_error(tmp_path):
    device = tmp_path / 'cpu_dma_latency'
    device.write_bytes(b'\x01\x02')
    with pytest.raises(CpuLatencyError, match='read 2 bytes, expected 4'):
        current_latency_us(str(device))


# Needs root, as the namespace tests do: without it the request's error says so.
def test_the_kernel_applies_the_request_while_it_is_held():
    before = current_latency_us()
    with CpuLatencyRequest(7):
        assert current_latency_us() <= 7  # The strictest request of all holders wins.
    assert current_latency_us() == before

"""The Zenoh transport's pure parts: keys, stamps, echoes, configurations (no session)."""

from __future__ import annotations

import pytest
from swarm_bridge.errors import LinkError, ProtocolError
from swarm_bridge.zenoh_link.config import (access_control, router_config, session_config,
                                            ZenohLinkConfig)
from swarm_bridge.zenoh_link.keys import (clock_key, decode_echo_query, decode_echo_reply,
                                          encode_echo_query, encode_echo_reply,
                                          ros_name_to_key, Stamps, states_key)


def test_keys_follow_zenoh_bridge_ros2dds():
    assert states_key('ucla') == ros_name_to_key('/ucla/states') == 'ucla/states'
    assert ros_name_to_key('/states', namespace='/ucla') == 'ucla/states'
    assert clock_key('eth') == 'eth/bridge/clock'
    with pytest.raises(ProtocolError, match='does not start'):
        ros_name_to_key('ucla/states')


def test_stamps_and_echoes_round_trip_and_refuse_bad_bytes():
    stamps = Stamps(session_id=2**64 - 1, link_seq=7, send_ns=-1, source_ns=2**62)
    assert Stamps.decode(stamps.encode()) == stamps
    with pytest.raises(ProtocolError, match='without'):
        Stamps.decode(None)
    with pytest.raises(ProtocolError, match='bytes'):
        Stamps.decode(stamps.encode()[:-1])
    with pytest.raises(ProtocolError, match='version'):
        Stamps.decode(b'\x09' + stamps.encode()[1:])
    assert decode_echo_query(encode_echo_query(5)) == 5
    assert decode_echo_reply(encode_echo_reply(1, 2, 3)) == (1, 2, 3)
    with pytest.raises(ProtocolError):
        decode_echo_query(b'')
    with pytest.raises(ProtocolError):
        decode_echo_reply(b'\0' * 8)


@pytest.mark.parametrize('settings, match', [
    ({'mode': 'router', 'listen': ('tcp/127.0.0.1:7447',)}, 'mode'),
    ({'mode': 'client'}, 'routers'),
    ({'mode': 'client', 'connect': ('tcp/a:1',), 'listen': ('tcp/b:1',)}, 'listen'),
    ({'mode': 'peer'}, 'listen or connect'),
    ({'connect': ('127.0.0.1:7447',)}, 'protocol/host:port'),
    ({'connect': ('tcp/127.0.0.1:7447',), 'peers': ('uc', 'uc')}, 'twice'),
    ({'connect': ('tcp/127.0.0.1:7447',), 'peers': ('ucla',)}, 'itself'),
    ({'connect': ('tcp/127.0.0.1:7447',), 'dead_timeout_s': 0.05}, 'exceed'),
])
def test_bad_settings_are_named(settings, match):
    fields = {'site': 'ucla', 'peers': ('uc',), 'tls': None, **settings}
    with pytest.raises(LinkError, match=match):
        ZenohLinkConfig(**fields).check()


def test_with_tls_only_tls_or_quic_endpoints(certs):
    config = ZenohLinkConfig(site='ucla', peers=('uc',), tls=certs['ucla'],
                             connect=('tcp/127.0.0.1:7447',))
    with pytest.raises(LinkError, match='tls, quic'):
        config.check()


def test_a_peer_enforces_the_access_control_a_client_leaves_it_to_the_router(certs):
    peer = session_config(ZenohLinkConfig(site='ucla', peers=('uc',), tls=certs['ucla'],
                                          listen=('tls/0.0.0.0:7447',)))
    client = session_config(ZenohLinkConfig(site='ucla', peers=('uc',), tls=certs['ucla'],
                                            mode='client', connect=('tls/r:7447',)))
    assert peer['access_control'] == access_control(['uc'])
    assert 'access_control' not in client
    tls = peer['transport']['link']['tls']
    assert tls['enable_mtls'] and tls['listen_certificate'] == certs['ucla'].cert
    assert 'listen_certificate' not in client['transport']['link']['tls']


def test_the_access_control_gives_each_site_its_own_keys_only():
    acl = access_control(['ucla', 'uc'])
    assert acl['default_permission'] == 'deny'
    own = {rule['id']: rule for rule in acl['rules']}
    assert own['own_ucla']['key_exprs'] == ['ucla/**'] and 'put' in own['own_ucla']['messages']
    assert 'put' not in own['read']['messages'] and own['forward']['flows'] == ['egress']
    subjects = {subject['id']: subject for subject in acl['subjects']}
    assert subjects['site_uc']['cert_common_names'] == ['uc']
    assert {'rules': ['own_uc'], 'subjects': ['site_uc']} in acl['policies']


def test_router_config(certs):
    config = router_config(['tls/0.0.0.0:7447'], certs['uc'], ['ucla'])
    assert config['mode'] == 'router' and 'access_control' in config
    assert 'access_control' not in router_config(['tcp/0.0.0.0:7447'], None, ['ucla'])
    with pytest.raises(LinkError, match='at least one'):
        router_config([], None, [])


def test_the_router_command_names_what_is_missing(capsys, certs):
    from swarm_bridge.zenoh_link import router
    assert router.main(['--listen', 'tls/127.0.0.1:7447']) == 1
    assert '--ca, --cert and --key are required' in capsys.readouterr().err
    files = certs['uc']
    assert router.main(['--listen', 'tcp/127.0.0.1:7447', '--ca', files.ca, '--cert',
                        files.cert, '--key', files.key]) == 1
    assert 'the protocol must be one of tls, quic' in capsys.readouterr().err

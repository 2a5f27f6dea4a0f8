"""The runner's site monitor: built while the site already streams, it sees every topic."""

from rclpy.node import Node
from swarm_experiments.monitor import MonitorThread, SiteMonitor
from swarm_msgs.msg import LinkStats, StateMatrix
from swarm_msgs_py.qos import STATE_QOS, STATUS_QOS
from swarm_testing.ros import DISCOVERY_TIMEOUT_S, executor_for, ros_context, spin_until


def matrix(site, seq, ids):
    msg = StateMatrix(site=site, seq=seq, leader_id=-1)
    msg.header.frame_id = 'arena'
    msg.ids = ids
    msg.x = msg.y = msg.vx = msg.vy = msg.theta = [0.0] * len(ids)
    return msg


def test_monitor_started_while_states_stream_in_at_500_hz_keeps_spinning(ros_domain):
    """Issue 18: the first callbacks come the moment the thread starts; none may fail."""
    with ros_context(ros_domain) as context, executor_for(context) as executor, \
            ros_context(ros_domain) as monitor_context:
        site = Node('test_site', namespace='/ucla', context=context)
        own = site.create_publisher(StateMatrix, 'states', STATE_QOS)
        remote = site.create_publisher(StateMatrix, 'remote/states', STATE_QOS)
        stats = site.create_publisher(LinkStats, 'bridge/link_stats', STATUS_QOS)
        sent = []

        def publish():
            sent.append(len(sent))
            own.publish(matrix('ucla', len(sent), [1, 2]))
            remote.publish(matrix('uc', len(sent), [101]))
            stats.publish(LinkStats(site='ucla', peer='uc', received=len(sent)))
        site.create_timer(0.002, publish)
        executor.add_node(site)
        spin_until(executor, lambda: len(sent) > 50, 30.0, 'the site to stream')
        thread = MonitorThread(SiteMonitor('ucla', monitor_context), monitor_context)
        try:
            def seen():
                states, remotes, links = thread.monitor.snapshot()
                return states is not None and 'uc' in remotes and 'uc' in links
            spin_until(executor, seen, DISCOVERY_TIMEOUT_S, 'the monitor to see all three')
            received = thread.monitor.remote_received
            spin_until(executor, lambda: thread.monitor.remote_received > received + 100,
                       30.0, 'the monitor to keep receiving')
            assert thread.spinning
            assert thread.monitor.rejected == 0
            states, remotes, _ = thread.monitor.snapshot()
            assert states.site == 'ucla' and states.ids.tolist() == [1, 2]
            assert remotes['uc'].ids.tolist() == [101]
        finally:
            thread.stop()
            site.destroy_node()
    assert not thread.spinning

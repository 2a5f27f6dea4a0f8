"""Plot records and schemas: JSON-safe numbers, types, the matrix delay."""

from __future__ import annotations

import json

import pytest
from swarm_viz.plots import (CONTROLLER_STATUS, delay_batch, DELAY_BATCH_SCHEMA, delay_record,
                             LINK_STATS, MATRIX_DELAY)


def test_a_link_stats_record_is_valid_json_with_nan_as_null():
    values = dict.fromkeys(LINK_STATS.names, 3)
    values.update(site='ucla', peer='uc', connected=1, delay_p95=float('nan'),
                  delay_max=float('inf'), delay_p50=0.02)
    record = LINK_STATS.record(values, 1_500_000_000)
    assert record['stamp'] == {'sec': 1, 'nsec': 500_000_000}
    assert record['connected'] is True
    assert (record['lost'], record['delay_p50']) == (3, 0.02)
    assert (record['delay_p95'], record['delay_max']) == (None, None)
    assert json.loads(json.dumps(record, allow_nan=False)) == record


def test_controller_status_arrays_are_lists_of_their_item_type():
    values = {'site': 'uc', 'local_robots': 10, 'remote_robots': 0, 'leader_known': False,
              'stale_sites': ('ucla',), 'stale_ages': (1.5,), 'steps': 9, 'skipped_steps': 1}
    record = CONTROLLER_STATUS.record(values, 0)
    assert (record['stale_sites'], record['stale_ages']) == (['ucla'], [1.5])
    assert record['leader_known'] is False


def test_schemas_name_every_field_with_its_json_type():
    schema = CONTROLLER_STATUS.schema()
    assert schema['title'] == 'swarmnet.ControllerStatus'
    assert schema['type'] == 'object'
    properties = schema['properties']
    assert set(properties) == {'stamp', *CONTROLLER_STATUS.names}
    assert properties['stale_ages'] == {'type': 'array', 'items': {'type': 'number'}}
    assert properties['local_robots'] == {'type': 'integer'}
    assert LINK_STATS.schema()['properties']['delay_p50'] == {'type': ['number', 'null']}


def test_the_delay_of_a_matrix_is_its_receive_time_minus_its_stamp():
    record = delay_record('remote/states', 'uc', 41, 2_000_000_000, 2_120_000_000)
    assert record == {'stamp': {'sec': 2, 'nsec': 0}, 'topic': 'remote/states', 'site': 'uc',
                      'seq': 41, 'delay_s': pytest.approx(0.12)}
    assert set(record) == {'stamp', *MATRIX_DELAY.names}


def test_a_delay_batch_lists_the_records_under_its_schema():
    records = [delay_record('states', 'ucla', seq, 0, 10_000_000) for seq in (3, 4)]
    assert delay_batch(records) == {'matrices': records}
    [field] = DELAY_BATCH_SCHEMA['properties']
    items = DELAY_BATCH_SCHEMA['properties'][field]['items']
    assert field == 'matrices' and set(items['properties']) == set(records[0])
    assert DELAY_BATCH_SCHEMA['title'] == 'swarmnet.MatrixDelays'

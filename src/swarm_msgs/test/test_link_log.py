import pytest
from swarm_msgs_py.errors import LinkLogError
from swarm_msgs_py.link_log import (CSV_COLUMNS, DelayRecord, link_log_name, LinkCsvLog,
                                    parse_link_log_name, read_link_log)


def record(seq, delay_s=0.1):
    return DelayRecord(seq=seq, send_ns=10 * seq, recv_ns=10 * seq + 7, stamp_ns=10 * seq - 3,
                       delay_s=delay_s, publish_delay_s=delay_s + 1e-9, rtt_s=0.25,
                       clock_offset_s=-0.003, connected_epoch=2)


def test_rows_written_are_read_back_exactly(tmp_path):
    path = tmp_path / link_log_name('ucla', 'uc')
    log = LinkCsvLog(path)
    for seq in (1, 2, 5):
        log.write(record(seq, delay_s=0.123456789))
    log.close()
    assert read_link_log(path) == [record(1, 0.123456789), record(2, 0.123456789),
                                   record(5, 0.123456789)]
    assert parse_link_log_name(path) == ('ucla', 'uc')


def test_appending_to_an_existing_log_writes_the_header_once(tmp_path):
    path = tmp_path / 'link_a_from_b.csv'
    for seq in (1, 2):
        log = LinkCsvLog(path)
        log.write(record(seq))
        log.close()
    lines = path.read_text().splitlines()
    assert lines[0] == ','.join(CSV_COLUMNS)
    assert len(lines) == 3


def test_a_last_row_cut_short_by_a_crash_is_left_out(tmp_path):
    path = tmp_path / 'link_a_from_b.csv'
    path.write_text(','.join(CSV_COLUMNS) + '\n' + ','.join(record(1).row()) + '\n3,30,37')
    assert read_link_log(path) == [record(1)]


def test_a_malformed_row_in_the_middle_is_an_error_naming_its_line(tmp_path):
    path = tmp_path / 'link_a_from_b.csv'
    path.write_text(','.join(CSV_COLUMNS) + '\n' + '1,x,3,4,5,6,7,8,9\n'
                    + ','.join(record(2).row()) + '\n')
    with pytest.raises(LinkLogError, match=r'link_a_from_b.csv:2: malformed row'):
        read_link_log(path)


def test_a_wrong_header_and_a_missing_file_are_named(tmp_path):
    path = tmp_path / 'link_a_from_b.csv'
    path.write_text('seq,delay\n1,2\n')
    with pytest.raises(LinkLogError, match='header is seq,delay'):
        read_link_log(path)
    with pytest.raises(LinkLogError, match='cannot read'):
        read_link_log(tmp_path / 'link_x_from_y.csv')


@pytest.mark.parametrize('name', ['links.csv', 'link_a_from_.csv', 'link__from_b.csv',
                                  'link_a_to_b.csv', 'link_a_from_b.txt'])
def test_names_outside_the_pattern_are_refused(name):
    with pytest.raises(LinkLogError, match='name is not'):
        parse_link_log_name(name)

"""The link delay log: one CSV file per direction of a site-to-site link, one row per matrix.

The bridge writes ``link_<site>_from_<peer>.csv`` (what ``site`` received from ``peer``); the
analysis, the benchmarks and the tests read it back through ``read_link_log``. Columns (all
times of the receiving site's clock unless named otherwise):

- ``seq``: the sender's sequence number of the matrix;
- ``send_ns``: when the sending bridge wrote it, sender clock, ns;
- ``recv_ns``: when this bridge read it, ns;
- ``stamp_ns``: the matrix's own header stamp, sender clock, ns;
- ``delay_s``: one-way delay, sender write to receiver read, corrected by the clock offset, s;
- ``publish_delay_s``: sender's DDS publish to this site's republish, corrected, s;
- ``rtt_s``: the round trip of the clock estimate in use, s;
- ``clock_offset_s``: peer clock minus this clock, as estimated, s;
- ``connected_epoch``: how many times this link had connected when the row was written.
"""

from __future__ import annotations

import csv
from dataclasses import dataclass
import os
import pathlib
from typing import TextIO

from swarm_msgs_py.errors import LinkLogError

CSV_COLUMNS = ('seq', 'send_ns', 'recv_ns', 'stamp_ns', 'delay_s', 'publish_delay_s', 'rtt_s',
               'clock_offset_s', 'connected_epoch')
_PREFIX, _INFIX, _SUFFIX = 'link_', '_from_', '.csv'


def link_log_name(site: str, peer: str) -> str:
    """File name of the log of what ``site`` received from ``peer``."""
    return f'{_PREFIX}{site}{_INFIX}{peer}{_SUFFIX}'


def parse_link_log_name(path: str | os.PathLike[str]) -> tuple[str, str]:
    """Return (site, peer) of a ``link_<site>_from_<peer>.csv`` path; raise LinkLogError."""
    name = pathlib.Path(path).name
    stem = name[len(_PREFIX):-len(_SUFFIX)]
    if (not name.startswith(_PREFIX) or not name.endswith(_SUFFIX) or _INFIX not in stem):
        raise LinkLogError(f'{path}: name is not link_<site>_from_<peer>.csv')
    site, peer = stem.split(_INFIX, 1)
    if not site or not peer:
        raise LinkLogError(f'{path}: name is not link_<site>_from_<peer>.csv')
    return site, peer


@dataclass(frozen=True)
class DelayRecord:
    """One received matrix, as one CSV row (columns in the module docstring)."""

    seq: int
    send_ns: int
    recv_ns: int
    stamp_ns: int
    delay_s: float
    publish_delay_s: float
    rtt_s: float
    clock_offset_s: float
    connected_epoch: int

    def row(self) -> tuple[str, ...]:
        """Format as CSV fields: integers exact, seconds to the nanosecond."""
        return (str(self.seq), str(self.send_ns), str(self.recv_ns), str(self.stamp_ns),
                f'{self.delay_s:.9f}', f'{self.publish_delay_s:.9f}', f'{self.rtt_s:.9f}',
                f'{self.clock_offset_s:.9f}', str(self.connected_epoch))

    @classmethod
    def from_row(cls, fields: list[str]) -> DelayRecord:
        """Parse one CSV row; raise ValueError if a field is missing or not a number."""
        if len(fields) != len(CSV_COLUMNS):
            raise ValueError(f'{len(fields)} fields, expected {len(CSV_COLUMNS)}')
        return cls(seq=int(fields[0]), send_ns=int(fields[1]), recv_ns=int(fields[2]),
                   stamp_ns=int(fields[3]), delay_s=float(fields[4]),
                   publish_delay_s=float(fields[5]), rtt_s=float(fields[6]),
                   clock_offset_s=float(fields[7]), connected_epoch=int(fields[8]))


class LinkCsvLog:
    """Append-only CSV delay log of one link; the header is written when the file is new."""

    def __init__(self, path: str | os.PathLike[str]) -> None:
        """Open (create or append to) ``path``; raise OSError if it cannot be written."""
        self.path = os.fspath(path)
        directory = os.path.dirname(self.path)
        if directory:
            os.makedirs(directory, exist_ok=True)
        self._file: TextIO = open(self.path, 'a', newline='', encoding='utf-8')
        self._writer = csv.writer(self._file)
        if self._file.tell() == 0:
            self._writer.writerow(CSV_COLUMNS)
            self._file.flush()
        self.rows = 0

    def write(self, record: DelayRecord) -> None:
        """Buffer one row; call ``flush`` regularly."""
        self._writer.writerow(record.row())
        self.rows += 1

    def flush(self) -> None:
        """Push buffered rows to the file."""
        self._file.flush()

    def close(self) -> None:
        """Flush and close."""
        if not self._file.closed:
            self._file.flush()
            self._file.close()


def read_link_log(path: str | os.PathLike[str]) -> list[DelayRecord]:
    """Read a link's CSV log back; raise LinkLogError naming the file and line of a bad row.

    A last row cut short (a writer killed mid-line) is left out; any other bad row is an error.
    """
    try:
        with open(path, newline='', encoding='utf-8') as file:
            rows = list(csv.reader(file))
    except (OSError, UnicodeDecodeError, csv.Error) as error:
        raise LinkLogError(f'cannot read {path}: {error}') from None
    if not rows or tuple(rows[0]) != CSV_COLUMNS:
        header = ','.join(rows[0]) if rows else 'nothing'
        raise LinkLogError(f'{path}: header is {header}, expected {",".join(CSV_COLUMNS)}')
    records = []
    for line, fields in enumerate(rows[1:], start=2):
        try:
            records.append(DelayRecord.from_row(fields))
        except ValueError as error:
            if line == len(rows) and len(fields) < len(CSV_COLUMNS):
                break
            raise LinkLogError(f'{path}:{line}: malformed row ({error})') from None
    return records

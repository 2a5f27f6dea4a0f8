"""The one YAML reader: the document, or the caller's error naming the file and the problem."""

import pytest
from swarm_msgs_py.yaml_file import read_yaml


class CallerError(Exception):
    """Stands for a package's own error class."""


def test_a_valid_file_gives_its_document(tmp_path):
    path = tmp_path / 'arena.yaml'
    path.write_text('size_m: [1.5, 2.0]\ntags: {0: a}\n')
    assert read_yaml(path, 'arena file', CallerError) == {'size_m': [1.5, 2.0], 'tags': {0: 'a'}}


def test_a_missing_file_raises_the_callers_error_with_the_reason(tmp_path):
    path = tmp_path / 'absent.yaml'
    with pytest.raises(CallerError, match=f'cannot read arena file {path}: No such file'):
        read_yaml(path, 'arena file', CallerError)


def test_broken_yaml_raises_the_callers_error_naming_the_file(tmp_path):
    path = tmp_path / 'broken.yaml'
    path.write_text('size_m: [1.5, 2.0\n')
    with pytest.raises(CallerError, match=f'scenario {path} is not valid YAML'):
        read_yaml(str(path), 'scenario', CallerError)

"""Docstrings checked by ament_pep257, Google convention (Args:/Returns:/Attributes: sections)."""

import pathlib

from ament_pep257.main import main
import pytest

PACKAGE_ROOT = pathlib.Path(__file__).resolve().parents[1]
PUBLIC_CODE = [
    str(path) for path in sorted(PACKAGE_ROOT.iterdir())
    if path.name != 'test' and (path.suffix == '.py' or (path / '__init__.py').exists())]
# Test functions say what they check in their names; helpers there need no docstrings.
TEST_IGNORES = ['D100', 'D101', 'D102', 'D103', 'D104', 'D105', 'D106', 'D107']


@pytest.mark.linter
@pytest.mark.pep257
def test_pep257():
    rc_code = main(argv=[*PUBLIC_CODE, '--convention', 'google', '--add-ignore', 'D107'])
    rc_tests = main(argv=[str(PACKAGE_ROOT / 'test'), '--convention', 'google',
                          '--add-ignore', *TEST_IGNORES])
    assert rc_code == 0, 'Found docstring errors in the package (see output above)'
    assert rc_tests == 0, 'Found docstring errors in the tests (see output above)'

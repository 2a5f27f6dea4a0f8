"""docs/architecture.md is true of the code: every topic and service a node offers has its row."""

import ast
import functools
import pathlib
import re

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[3]
DOC = ROOT / 'docs' / 'architecture.md'
ENDPOINTS = {'create_publisher': 'topic', 'create_subscription': 'topic',
             'create_service': 'service', 'create_client': 'service'}


def product_modules():
    """Every Python module of the packages' own code (not their tests)."""
    return sorted(path for package in (ROOT / 'src').iterdir() if (package / 'setup.py').exists()
                  for path in (package / package.name).rglob('*.py'))


def module_constants(tree):
    """Module-level ``NAME = 'text'`` assignments of one module."""
    return {target.id: node.value.value for node in tree.body if isinstance(node, ast.Assign)
            and isinstance(node.value, ast.Constant) and isinstance(node.value.value, str)
            for target in node.targets if isinstance(target, ast.Name)}


def endpoint_name(argument, constants):
    """Return the relative name a call's name argument gives (None where it is computed)."""
    if isinstance(argument, ast.Constant) and isinstance(argument.value, str):
        return argument.value.lstrip('/')
    if isinstance(argument, ast.JoinedStr):
        # f'/{site}/states': the site's namespace, then the relative name.
        tail = argument.values[-1]
        if isinstance(tail, ast.Constant) and len(argument.values) >= 2:
            return tail.value.lstrip('/')
    if isinstance(argument, ast.Name):
        return constants.get(argument.id)
    return None


@functools.cache
def code_endpoints():
    """(kind, name, module) of every named topic and service the product code creates."""
    trees = {path: ast.parse(path.read_text(), str(path)) for path in product_modules()}
    constants = {}
    for tree in trees.values():
        constants.update(module_constants(tree))
    found = set()
    for path, tree in trees.items():
        for node in ast.walk(tree):
            if (isinstance(node, ast.Call) and isinstance(node.func, ast.Attribute)
                    and node.func.attr in ENDPOINTS and len(node.args) >= 2):
                name = endpoint_name(node.args[1], constants)
                if name:
                    found.add((ENDPOINTS[node.func.attr], name,
                               str(path.relative_to(ROOT / 'src'))))
    return frozenset(found)


def documented(section):
    """Return the first-column names of the rows of one ``## ...`` section's table."""
    text = DOC.read_text()
    start = text.index(f'## {section}')
    end = text.find('\n## ', start + 1)
    body = text[start:end if end >= 0 else None]
    return set(re.findall(r'^\| `([^`]+)` \|', body, re.M))


def test_the_scan_finds_the_sites_main_topics():
    names = {name for _, name, _ in code_endpoints()}
    # Found through a literal, an f-string and a module constant.
    assert {'states', 'remote/states', 'fleet_sim/contacts', 'safety/stop'} <= names


@pytest.mark.parametrize('kind,section', [('topic', 'Topics of one site'),
                                          ('service', 'Services of one site')])
def test_every_topic_and_service_of_the_code_has_its_row(kind, section):
    rows = documented(section)
    missing = sorted({(name, module) for found_kind, name, module in code_endpoints()
                      if found_kind == kind and name not in rows})
    assert not missing, f'not in the {section} table of {DOC}: {missing}'

"""docs/bringup.md is true of the code: its commands parse and its options exist."""

import pathlib
import re
import shlex

from overhead_tracker import offline
import pytest
from swarm_experiments import bringup, experiment
from testbed_drivers import fake_microcar, fake_player

GUIDE = pathlib.Path(__file__).resolve().parents[3] / 'docs' / 'bringup.md'
TOOLS = {'fake_microcar': fake_microcar.main, 'fake_player': fake_player.main,
         'calibrate': offline.calibrate_main,
         'calibrate_intrinsics': offline.calibrate_intrinsics_main}


def guide_commands():
    """Every command of the guide's bash blocks, continuation lines joined, as words."""
    blocks = re.findall(r'```bash\n(.*?)```', GUIDE.read_text(), re.S)
    commands = []
    for block in blocks:
        for line in block.replace('\\\n', ' ').splitlines():
            words = shlex.split(line.rstrip('&'))
            if words and words[0] != 'source':
                commands.append(words)
    return commands


def test_the_guide_has_site_experiment_and_tool_commands():
    programs = {pathlib.Path(words[0]).name for words in guide_commands()}
    assert programs == {'site.sh', 'experiment.sh', *TOOLS}


@pytest.mark.parametrize('words', [w for w in guide_commands()
                                   if w[0] in ('scripts/site.sh', 'scripts/experiment.sh')],
                         ids=lambda words: ' '.join(words[:3]))
def test_each_script_command_parses(words):
    parser = (bringup if words[0] == 'scripts/site.sh' else experiment).build_parser()
    parser.parse_args(words[1:])  # argparse exits (a failure) on an unknown option


@pytest.mark.parametrize('words', [w for w in guide_commands() if w[0].startswith('install/')],
                         ids=lambda words: pathlib.Path(words[0]).name)
def test_each_tool_command_uses_options_the_tool_has(words, capsys):
    with pytest.raises(SystemExit):
        TOOLS[pathlib.Path(words[0]).name](['--help'])
    usage = capsys.readouterr().out
    for option in (word for word in words[1:] if word.startswith('--')):
        assert f'{option} ' in usage or f'{option}\n' in usage, option


def test_the_option_table_names_the_parsers_options():
    site_options = bringup.build_parser().format_help()
    runner_options = experiment.build_parser().format_help()
    table = GUIDE.read_text().split('## The GPS relay')[0]
    for option in re.findall(r'`(--[a-z-]+)', table):
        assert option in site_options or option in runner_options, option

"""
The README and docs/ run as printed: every ```sh block is tagged, the cheap ones are run.

A shell block's info string says what the test does with it: ```sh run blocks are run
line by line (a line ending in a backslash continues) from the repository root, exactly as
printed, and must exit 0; any other tag names why a block is not run (the reasons in
``SKIPPED``), and an untagged or unknown tag fails the test, so every command is classified.
"""

import os
from pathlib import Path
import re
import subprocess

from conftest import REPO, TSPLIB
import pytest

DOCS = [REPO / 'README.md', *sorted((REPO / 'docs').glob('*.md'))]
RUN = 'run'
SKIPPED = {
    'make': 'make sets up .venv and runs the demo or the whole suite itself',
    'slow': 'takes minutes (missions, training, benchmarks)',
    'long-running': 'a node that runs until it is stopped',
    'ros2': 'needs a ROS 2 installation (no ros2 CLI here)',
}
BLOCK = re.compile(r'^```sh([^\n]*)\n(.*?)^```[ \t]*$', re.M | re.S)
ISSUE = re.compile(r'\bissues?\s*#?\d+', re.I)


def blocks(path: Path):
    """Yield (line number, tag, commands) of every ```sh block of ``path``."""
    text = path.read_text()
    for match in BLOCK.finditer(text):
        line = text.count('\n', 0, match.start()) + 1
        tag = match.group(1).strip()
        commands, pending = [], ''
        for raw in match.group(2).splitlines():
            if raw.rstrip().endswith('\\'):
                pending += raw.rstrip()[:-1] + ' '
                continue
            command = (pending + raw).strip()
            pending = ''
            if command and not command.startswith('#'):
                commands.append(command)
        yield line, tag, commands


def commands():
    """Every command of every ```sh block, as a pytest parameter named file:line."""
    cases = []
    for path in DOCS:
        for line, tag, block in blocks(path):
            for number, command in enumerate(block):
                where = f'{path.relative_to(REPO)}:{line}'
                cases.append(pytest.param(tag, command, id=f'{where}#{number}'))
    return cases


def test_every_shell_block_is_tagged_run_or_with_why_not():
    untagged = [f'{path.relative_to(REPO)}:{line} ```sh {tag}'.rstrip()
                for path in DOCS for line, tag, _ in blocks(path)
                if tag != RUN and tag not in SKIPPED]
    assert not untagged, ('tag each block `run` or one of '
                          f'{", ".join(SKIPPED)}:\n' + '\n'.join(untagged))


@pytest.mark.parametrize('tag, command', commands())
def test_command_runs_as_printed(tag, command):
    if tag != RUN:
        pytest.skip(f'```sh {tag}: {SKIPPED.get(tag, "untagged")}')
    if '../shared/data/tsplib/' in command and not TSPLIB.is_dir():
        pytest.skip(f'{TSPLIB} not available')
    env = {**os.environ, 'AMENT_PREFIX_PATH': str(REPO / '.venv')}
    completed = subprocess.run(['bash', '-c', command], cwd=REPO, env=env,
                               capture_output=True, text=True, timeout=600)
    assert completed.returncode == 0, (
        f'{command}\nexit {completed.returncode}\n{completed.stdout[-2000:]}\n'
        f'{completed.stderr[-2000:]}')


def test_the_readme_is_short_and_names_no_issues():
    readme = (REPO / 'README.md').read_text()
    assert len(readme.splitlines()) <= 350
    for path in DOCS:
        found = ISSUE.findall(path.read_text())
        assert not found, f'{path.relative_to(REPO)}: {found}'


def test_the_readme_tests_with_what_ci_runs():
    assert 'make test\n' in (REPO / '.ci' / 'run').read_text()
    lines = (REPO / 'README.md').read_text().splitlines()
    assert any(line.startswith('make test ') for line in lines)


def test_every_console_script_is_listed_and_its_help_run():
    scripts = re.findall(r"'([\w-]+) = nco2_ros[\w.]*:\w+'", (REPO / 'setup.py').read_text())
    assert 'planner' in scripts and 'nco2-solve' in scripts
    readme = (REPO / 'README.md').read_text()
    ran = {command for path in DOCS for _, tag, block in blocks(path) if tag == RUN
           for command in block}
    for script in scripts:
        assert f'`{script}`' in readme, script
        if script != 'planner':  # a ROS node: its arguments are --ros-args
            assert f'.venv/bin/{script} --help' in ran, script


def test_the_examples_are_what_make_examples_writes(tmp_path):
    import importlib.util

    spec = importlib.util.spec_from_file_location('make_examples',
                                                  REPO / 'examples' / 'make_examples.py')
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    module.write_map_example(tmp_path)
    for name in ('orchard.yaml', 'orchard.pgm', 'sites.txt'):
        assert (tmp_path / name).read_bytes() == (REPO / 'examples' / name).read_bytes(), name

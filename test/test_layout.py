"""The algorithm never imports ROS (only nco2_ros/ros/ may); every import is declared."""

import ast
from pathlib import Path
import subprocess
import sys

REPO = Path(__file__).resolve().parents[1]
PACKAGE = REPO / 'nco2_ros'
ROS_MODULES = ('rclpy', 'rosidl', 'geometry_msgs', 'nav_msgs', 'std_msgs', 'std_srvs',
               'diagnostic_msgs', 'visualization_msgs', 'sensor_msgs', 'ament_index_python')


def library_files():
    return [p for p in PACKAGE.rglob('*.py') if 'ros' not in p.relative_to(PACKAGE).parts[:-1]]


def test_library_sources_do_not_import_ros():
    offenders = []
    for path in library_files():
        for node in ast.walk(ast.parse(path.read_text())):
            names = []
            if isinstance(node, ast.Import):
                names = [alias.name for alias in node.names]
            elif isinstance(node, ast.ImportFrom) and node.module:
                names = [node.module]
            offenders += [f'{path.name}: {n}' for n in names if n.split('.')[0] in ROS_MODULES]
    assert library_files() and not offenders


def test_importing_the_library_loads_no_ros_module():
    code = ('import sys, nco2_ros, nco2_ros.cli, nco2_ros.plotting, nco2_ros.walk; '
            f'print([m for m in sys.modules if m.split(".")[0] in {ROS_MODULES!r}])')
    out = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True,
                         check=True).stdout
    assert out.strip() == '[]'


def test_the_node_and_the_other_methods_run_without_highspy():
    # A None entry in sys.modules makes `import highspy` fail as if it were not installed.
    code = ('import sys; sys.modules["highspy"] = None\n'
            'import nco2_ros.ros.planner\n'
            'from nco2_ros import Problem, solve, SolveParams\n'
            'p = Problem.from_coordinates([[0, 0], [1, 0], [2, 0]], [0, 1, 0], 0, 2, 9.0, 0.1)\n'
            'for method in ("baseline", "nco2", "local"):\n'
            '    assert solve(p, SolveParams(method=method)).meets_pf\n'
            'try:\n'
            '    solve(p, SolveParams(method="milp"))\n'
            'except ValueError as error:\n'
            '    assert "highspy" in str(error)\n'
            'else:\n'
            '    raise AssertionError("milp ran without highspy")\n')
    done = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True,
                          timeout=120)
    assert done.returncode == 0, done.stderr


# Python module -> rosdep key, where the two names differ.
ROSDEP_KEYS = {'numpy': 'python3-numpy', 'yaml': 'python3-yaml', 'scipy': 'python3-scipy',
               'matplotlib': 'python3-matplotlib', 'tqdm': 'python3-tqdm', 'PIL': 'python3-pil',
               'torch': 'python3-torch', 'numba': 'python3-numba'}


def test_every_runtime_import_is_declared_in_package_xml():
    import re
    import xml.etree.ElementTree as ElementTree

    imported, at_top = set(), set()
    for source in (REPO / 'nco2_ros').rglob('*.py'):
        tree = ast.parse(source.read_text())
        for node in ast.walk(tree):
            if isinstance(node, ast.Import):
                names = {alias.name.split('.')[0] for alias in node.names}
            elif isinstance(node, ast.ImportFrom) and node.level == 0:
                names = {node.module.split('.')[0]}
            else:
                continue
            imported |= names
            if node in tree.body:
                at_top |= names
    # Optional extras (requirements-bench.txt, e.g. Ray) are imported where asked for only.
    extras = set(re.findall(r'^([A-Za-z0-9_-]+)==', (REPO / 'requirements-bench.txt').read_text(),
                            re.M))
    assert not extras & at_top, f'optional extras imported at module level: {extras & at_top}'
    imported -= extras
    third_party = {m for m in imported if m not in sys.stdlib_module_names and m != 'nco2_ros'}
    text = (REPO / 'package.xml').read_text()
    declared = {e.text for e in ElementTree.fromstring(text).iter('exec_depend')}
    pip_only = set(re.search(r'pip-only[^:]*:(.*?)-->', text, re.S).group(1).replace(
        ',', ' ').split()) & third_party
    missing = {m for m in third_party - pip_only if ROSDEP_KEYS.get(m, m) not in declared}
    assert not missing, f'imported but not in package.xml: {sorted(missing)}'
    requirements = (REPO / 'requirements.txt').read_text()
    assert all(re.search(rf'^{name}==', requirements, re.M) for name in pip_only)

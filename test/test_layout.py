"""
The package's layers: each folder imports only the folders below it; only ros/ imports ROS.

Every third-party import is declared in package.xml.
"""

import ast
from pathlib import Path
import subprocess
import sys

REPO = Path(__file__).resolve().parents[1]
PACKAGE = REPO / 'nco2_ros'
ROS_MODULES = ('rclpy', 'rosidl', 'geometry_msgs', 'nav_msgs', 'std_msgs', 'std_srvs',
               'diagnostic_msgs', 'visualization_msgs', 'sensor_msgs', 'ament_index_python')


# Bottom up; a module may import its own layer and the layers before it.
LAYERS = ('core', 'maps', 'instances', 'energy', 'search', 'heatmap', 'solver', 'mission', 'cli',
          'ros')


def layer_of(module: str) -> int | None:
    """Return the layer index of a dotted ``nco2_ros`` module (None: the package itself)."""
    parts = module.split('.')
    return LAYERS.index(parts[1]) if len(parts) > 1 and parts[1] != '__init__' else None


def package_imports(path: Path):
    """Yield every ``nco2_ros`` module that ``path`` imports, with the line."""
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            modules = [alias.name for alias in node.names]
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            modules = [node.module]
        else:
            continue
        for module in modules:
            if module.split('.')[0] == 'nco2_ros':
                yield module, node.lineno


def test_every_module_lives_in_a_layer_folder():
    loose = [p.name for p in PACKAGE.glob('*.py') if p.name != '__init__.py']
    assert not loose, f'modules outside the layer folders: {loose}'
    folders = {p.name for p in PACKAGE.iterdir() if (p / '__init__.py').exists()}
    assert folders == set(LAYERS)


def test_each_layer_imports_only_the_layers_below_it():
    upward = []
    for path in PACKAGE.rglob('*.py'):
        own = layer_of('.'.join(path.relative_to(REPO).with_suffix('').parts))
        if own is None:
            continue  # nco2_ros/__init__.py: the public API re-exports from every layer
        for module, line in package_imports(path):
            used = layer_of(module)
            if used is None or used > own:
                upward.append(f'{path.relative_to(REPO)}:{line} imports {module}')
    assert not upward, '\n'.join(upward)


def is_module(dotted: str) -> bool:
    path = REPO.joinpath(*dotted.split('.'))
    return path.with_suffix('.py').exists() or (path / '__init__.py').exists()


def test_no_private_name_is_used_across_modules():
    private = []
    for path in [*PACKAGE.rglob('*.py'), *(REPO / 'test').rglob('*.py'),
                 *(REPO / 'benchmarks').glob('*.py')]:
        tree = ast.parse(path.read_text())
        modules = set()  # local names of imported nco2_ros modules
        for node in ast.walk(tree):
            if isinstance(node, ast.ImportFrom) and (node.module or '').startswith('nco2_ros'):
                private += [f'{path.relative_to(REPO)}:{node.lineno} {node.module}.{a.name}'
                            for a in node.names if a.name.startswith('_')]
                modules |= {a.asname or a.name for a in node.names
                            if is_module(f'{node.module}.{a.name}')}
            elif isinstance(node, ast.Import):
                modules |= {a.asname for a in node.names
                            if a.asname and a.name.startswith('nco2_ros')}
        private += [f'{path.relative_to(REPO)}:{node.lineno} {node.value.id}.{node.attr}'
                    for node in ast.walk(tree)
                    if isinstance(node, ast.Attribute) and isinstance(node.value, ast.Name)
                    and node.value.id in modules and node.attr.startswith('_')
                    and not node.attr.startswith('__')]
    assert not private, '\n'.join(private)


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
    code = ('import sys, nco2_ros, nco2_ros.cli.solve, nco2_ros.cli.plotting, '
            'nco2_ros.heatmap.walk; '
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


def test_the_public_api_exports_the_team_planner_and_warm_up():
    import nco2_ros

    for name in ('Team', 'TeamParams', 'solve_team', 'warm_up', 'solve', 'SolveParams'):
        assert name in nco2_ros.__all__ and hasattr(nco2_ros, name)
    assert nco2_ros.SolveParams().method == 'guided'  # the node's and the command lines'

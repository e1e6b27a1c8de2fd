"""Tests of the YAML parameter loading (servo_ros.core.config)."""

from __future__ import annotations

from pathlib import Path

import pytest

from servo_ros.core.config import (
    coerce,
    config_dir,
    foreign,
    load_files,
    load_scenario,
    loop_params,
    node_values,
    profile_params,
    read_sections,
    scenario_file,
    section_matches,
)
from servo_ros.core.params import Allocation, DerivativeKind, IntegralForm, LoopParams
from servo_ros.core.reference import ProfileKind
from servo_ros.core.schema import NODES, PARAMETERS, specs_for
from servo_ros.errors import ConfigError

SCENARIOS = sorted(p.stem for p in (config_dir() / 'scenarios').glob('*.yaml'))


def _write(tmp_path: Path, name: str, text: str) -> Path:
    p = tmp_path / name
    p.write_text(text)
    return p


def _error(paths: list[Path]) -> str:
    with pytest.raises(ConfigError) as info:
        load_files(paths)
    msg = str(info.value)
    assert '\n' not in msg  # one line
    return msg


def test_config_dir_holds_the_default_file() -> None:
    d = config_dir()
    assert (d / 'servo_loop.yaml').is_file()
    assert set(SCENARIOS) >= {'default', 'large_step', 'paper', 'conventional'}


@pytest.mark.parametrize('name', SCENARIOS)
def test_every_scenario_loads(name: str) -> None:
    s = load_scenario(name)
    assert s.name == name
    assert isinstance(s.loop, LoopParams)
    assert s.duration > 0.0
    assert s.files[0] == config_dir() / 'servo_loop.yaml'
    assert s.files[1] == scenario_file(name)
    # the scenario names itself in its file, for the records
    for node in NODES:
        assert s.values[node]['scenario'] == name


def test_scenarios_configure_what_they_claim() -> None:
    paper = load_scenario('paper').loop
    # Wang 1979: ideal PD, R3 neglected, Kg = 356 V/rad, Td = 0.1 s
    assert paper.derivative.kind is DerivativeKind.IDEAL_PD
    assert paper.integral.form is IntegralForm.R3_NEGLECTED
    assert (paper.amplifier.kg, paper.derivative.td) == (356.0, 0.1)
    assert load_scenario('conventional').loop.allocation is Allocation.CONVENTIONAL
    large = load_scenario('large_step')
    assert large.theta0 == pytest.approx(0.008726646259971648, rel=1e-15)  # 0.5 deg
    fast = load_scenario('fast_start')
    assert fast.omega0 == pytest.approx(0.3490658503988659, rel=1e-15)  # 20 deg/s
    assert load_scenario('sine_tracking').profile.kind is ProfileKind.SINE


def test_defaults_fill_every_node() -> None:
    values = load_files([])
    assert set(values) == set(NODES)
    for node in NODES:
        assert set(values[node]) == {p.name for p in specs_for(node)}
        for p in specs_for(node):
            assert values[node][p.name] == p.default


def test_sections_of_other_nodes_are_ignored(tmp_path: Path) -> None:
    # a robot-wide file: another node's section, rclpy's own parameters, a foreign /** key
    f = _write(
        tmp_path,
        'robot.yaml',
        'camera_driver:\n  ros__parameters:\n    kg: -1.0\n    fps: 30\n'
        '/**:\n  ros__parameters:\n    use_sim_time: true\n    robot_name: t1\n'
        '    qos_overrides:\n      /turntable/joint_states:\n        publisher:\n'
        '          depth: 10\n'
        'plant:\n  ros__parameters:\n    start_type_description_service: false\n',
    )
    assert load_files([f]) == load_files([])
    assert foreign(read_sections([f])) == ['robot_name']


def test_unknown_parameter_in_a_node_section(tmp_path: Path) -> None:
    f = _write(tmp_path, 'a.yaml', '/**/controller:\n  ros__parameters:\n    kgg: 1.0\n')
    msg = _error([f])
    assert str(f) in msg
    assert "unknown parameter 'kgg'" in msg
    assert "'/controller'" in msg


def test_parameter_of_another_node(tmp_path: Path) -> None:
    f = _write(tmp_path, 'a.yaml', 'reference:\n  ros__parameters:\n    kg: 1.0\n')
    msg = _error([f])
    assert str(f) in msg
    assert "'kg'" in msg
    assert 'does not belong' in msg


@pytest.mark.parametrize(
    ('line', 'name', 'what'),
    [
        ("kg: 'fast'", 'kg', 'must be a number'),
        ('kg: true', 'kg', 'must be a number'),
        ('kg: .nan', 'kg', 'finite'),
        ('lead_stages: 5.5', 'lead_stages', 'must be an integer'),
        ('computation_delay: 1', 'computation_delay', 'true or false'),
        ('allocation: 3', 'allocation', 'must be a string'),
        ('allocation: first', 'allocation', 'is not one of integral_first, conventional'),
        ('kg: -1.0', 'kg', 'out of range: allowed [1e-06, 1e+09]'),
        ('lead_stages: 13', 'lead_stages', 'out of range: allowed [1, 12]'),
        ('sample_period: 0.5', 'sample_period', 'out of range'),
    ],
)
def test_bad_values_name_file_and_parameter(
    tmp_path: Path, line: str, name: str, what: str
) -> None:
    f = _write(tmp_path, 'bad.yaml', f'/**:\n  ros__parameters:\n    {line}\n')
    msg = _error([f])
    assert str(f) in msg
    assert f"'{name}'" in msg
    assert what in msg


def test_bad_list_values(tmp_path: Path) -> None:
    for line in ("sines: ['a', 1, 2]", 'sines: 3.0', 'sines: [1.0, .inf, 0.0]'):
        f = _write(tmp_path, 'bad.yaml', f'reference:\n  ros__parameters:\n    {line}\n')
        msg = _error([f])
        assert "'sines'" in msg
        assert str(f) in msg


def test_bad_yaml(tmp_path: Path) -> None:
    f = _write(tmp_path, 'broken.yaml', '/**:\n  ros__parameters:\n    kg: [1.0\n    td: 2\n')
    msg = _error([f])
    assert str(f) in msg
    assert 'not valid YAML' in msg
    assert 'line' in msg


@pytest.mark.parametrize(
    ('text', 'what'),
    [
        ('- kg\n- td\n', 'top level'),
        ('/**:\n  kg: 1.0\n', 'must contain ros__parameters'),
        ('/**:\n  ros__parameters: {}\n  kg: 1\n', 'only ros__parameters'),
        ('/**:\n  ros__parameters: [1, 2]\n', 'must be a mapping'),
    ],
)
def test_bad_layout(tmp_path: Path, text: str, what: str) -> None:
    f = _write(tmp_path, 'layout.yaml', text)
    msg = _error([f])
    assert str(f) in msg
    assert what in msg


def test_missing_file(tmp_path: Path) -> None:
    f = tmp_path / 'nope.yaml'
    msg = _error([f])
    assert str(f) in msg
    assert 'does not exist' in msg


def test_empty_file_changes_nothing(tmp_path: Path) -> None:
    f = _write(tmp_path, 'empty.yaml', '# nothing\n')
    assert load_files([f]) == load_files([])


def test_later_files_override_earlier(tmp_path: Path) -> None:
    a = _write(tmp_path, 'a.yaml', '/**:\n  ros__parameters:\n    kg: 100.0\n    td: 0.2\n')
    b = _write(tmp_path, 'b.yaml', '/**:\n  ros__parameters:\n    kg: 200.0\n')
    ab = load_files([a, b])
    ba = load_files([b, a])
    assert ab['controller']['kg'] == 200.0
    assert ba['controller']['kg'] == 100.0
    assert ab['controller']['td'] == ba['controller']['td'] == 0.2  # untouched by b
    # a node section and /** override each other by file order too
    c = _write(tmp_path, 'c.yaml', 'controller:\n  ros__parameters:\n    kg: 300.0\n')
    vals = load_files([a, c])
    assert vals['controller']['kg'] == 300.0
    assert vals['plant']['kg'] == 100.0  # the node section targets that node only
    assert load_files([c, a])['controller']['kg'] == 100.0


def test_all_nodes_section_reaches_every_node_that_reads_the_parameter(tmp_path: Path) -> None:
    f = _write(
        tmp_path,
        'all.yaml',
        '/**:\n  ros__parameters:\n    sample_period: 0.002\n    initial_theta: 0.1\n',
    )
    vals = load_files([f])
    for node in NODES:
        assert vals[node]['sample_period'] == 0.002
    # a parameter only the plant declares goes to the plant only
    assert vals['plant']['initial_theta'] == 0.1
    assert all('initial_theta' not in vals[n] for n in NODES if n != 'plant')


def test_integers_are_accepted_for_floats(tmp_path: Path) -> None:
    f = _write(tmp_path, 'int.yaml', '/**:\n  ros__parameters:\n    kg: 356\n')
    v = load_files([f])['controller']['kg']
    assert isinstance(v, float)
    assert v == 356.0


def test_load_scenario_extra_files_and_duration(tmp_path: Path) -> None:
    extra = _write(tmp_path, 'x.yaml', '/**:\n  ros__parameters:\n    kg: 500.0\n')
    s = load_scenario('large_step', extra_files=[extra], duration=1.5)
    assert s.loop.amplifier.kg == 500.0
    assert s.duration == 1.5
    assert s.files[-1] == extra
    for bad in (0.0, -1.0, float('nan')):
        with pytest.raises(ConfigError, match="'duration'"):
            load_scenario('default', duration=bad)


def test_unknown_scenario_lists_the_known_ones() -> None:
    with pytest.raises(ConfigError) as info:
        load_scenario('no_such_scenario')
    msg = str(info.value)
    assert "'no_such_scenario'" in msg
    for name in SCENARIOS:
        assert name in msg


def test_inconsistent_values_are_rejected_by_the_dataclasses(tmp_path: Path) -> None:
    # each value is in its own range, but tau_pole <= tau_zero is not a lag
    f = _write(tmp_path, 'lag.yaml', '/**:\n  ros__parameters:\n    tau_pole: 0.1\n')
    vals = load_files([f])
    with pytest.raises(ConfigError, match="'tau_pole'"):
        loop_params(vals['controller'])


def test_profile_params(tmp_path: Path) -> None:
    f = _write(
        tmp_path,
        'sines.yaml',
        'reference:\n  ros__parameters:\n    profile: sines\n'
        '    sines: [1.0e-3, 0.5, 0.0, 2.0e-4, 3.0, 1.0]\n',
    )
    prof = profile_params(load_files([f])['reference'])
    assert prof.kind is ProfileKind.SINES
    assert prof.sines == ((1e-3, 0.5, 0.0), (2e-4, 3.0, 1.0))
    g = _write(tmp_path, 'pairs.yaml', 'reference:\n  ros__parameters:\n    sines: [1.0, 2.0]\n')
    with pytest.raises(ConfigError, match=r"'sines'.*triples"):
        profile_params(load_files([g])['reference'])
    csv = _write(tmp_path, 'table.csv', 't,theta\n0,0\n1,0.01\n')
    t = _write(
        tmp_path,
        'table.yaml',
        f"reference:\n  ros__parameters:\n    profile: table\n    csv_path: '{csv}'\n"
        '    offset: 0.5\n',
    )
    tab = profile_params(load_files([t])['reference'])
    assert tab.kind is ProfileKind.TABLE
    assert tab.sample(0.5)[0] == pytest.approx(0.505, rel=1e-15)


def test_schema_and_loader_agree_on_every_default() -> None:
    # every parameter's default passes the loader's own checks
    for p in PARAMETERS:
        assert coerce(p, p.default) == p.default


@pytest.mark.parametrize(
    ('pattern', 'fqn', 'hit'),
    [  # measured with rclpy 7.1: a section with each key, node 'n' in '/' and in '/t1'
        ('/**', '/n', True),
        ('/**', '/t1/n', True),
        ('/n', '/n', True),
        ('/n', '/t1/n', False),
        ('/*/n', '/n', False),
        ('/*/n', '/t1/n', True),
        ('/t1/n', '/t1/n', True),
        ('/t1/*', '/t1/n', True),
        ('/t1/**', '/t1/n', True),
        ('/**/n', '/n', True),
        ('/**/n', '/t1/n', True),
        ('/**/t1/n', '/n', False),
        ('/*', '/n', True),
        ('/*', '/t1/n', False),
        ('/**/*', '/t1/n', True),
    ],
)
def test_section_matching_follows_rcl(pattern: str, fqn: str, hit: bool) -> None:
    assert section_matches(pattern, fqn) is hit


def test_precedence_follows_rcl(tmp_path: Path) -> None:
    """Sections keep the order in which their key first appeared (measured with rclpy 7.1).

    ``a`` = ``/**`` then ``controller``; ``b`` = ``/**`` only; ``c`` = ``controller`` only.
    rclpy gave: a,b -> node section; c,b -> /** (the node section came first).
    """
    a = _write(
        tmp_path,
        'a.yaml',
        '/**:\n  ros__parameters:\n    kg: 1.0\n    td: 1.0\n'
        'controller:\n  ros__parameters:\n    kg: 2.0\n',
    )
    b = _write(tmp_path, 'b.yaml', '/**:\n  ros__parameters:\n    kg: 3.0\n    td: 3.0\n')
    c = _write(tmp_path, 'c.yaml', 'controller:\n  ros__parameters:\n    kg: 5.0\n')
    kg_td = lambda *fs: tuple(load_files(list(fs))['controller'][k] for k in ('kg', 'td'))  # noqa: E731
    assert kg_td(a, b) == (2.0, 3.0)
    assert kg_td(b, a) == (2.0, 1.0)
    assert kg_td(c, b) == (3.0, 3.0)


def test_namespaced_sections(tmp_path: Path) -> None:
    f = _write(
        tmp_path,
        'ns.yaml',
        '/**/plant:\n  ros__parameters:\n    initial_theta: 0.1\n'
        '/table1/plant:\n  ros__parameters:\n    initial_omega: 0.2\n'
        'table2:\n  plant:\n    ros__parameters:\n      initial_omega: 0.3\n',
    )
    sections = read_sections([f])
    for ns, omega in (('/', 0.0), ('/table1', 0.2), ('/table2', 0.3)):
        v = load_files([f], namespace=ns)['plant']
        assert (v['initial_theta'], v['initial_omega']) == (0.1, omega)
    assert node_values(sections, 'plant', fqn='/x/y/plant')['initial_theta'] == 0.1

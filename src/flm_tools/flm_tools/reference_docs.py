"""Topic and parameter reference tables, generated from the code so the docs cannot drift.

``python -m flm_tools.reference_docs > docs/reference.md`` regenerates docs/reference.md; a test checks
that the committed file equals the output. The parameter tables come from the same
:class:`~flm_core.parameters.ParameterSpec` tables the nodes declare (it imports the node modules
for them, so it needs the ROS message packages, not a running graph).
"""

from __future__ import annotations

from flm_controller.observer_node import OBSERVER_NODE_SPECS
from flm_controller.smc_node import CONTROLLER_NODE_SPECS
from flm_core.damping import DAMPING_SPECS
from flm_core.laws import CONTROLLER_SPECS
from flm_core.observers import OBSERVER_SPECS
from flm_core.parameters import ParameterSpec, SpecTable
from flm_core.plant import plant_specs
from flm_core.references import REFERENCE_SPECS
from flm_plant.plant_node import plant_node_specs
from flm_ros_common.interface import QOS, TAP_BATCH, TOPIC_SPECS, QosSpec, TopicSpec
from flm_tools import live_view, recorder, replay
from flm_tools.scene_markers import SCENE_TOPIC, SCENE_TYPE

__all__ = ['TOPIC_ROWS', 'topic_table', 'parameter_table', 'node_spec_tables', 'render',
           'readme_section', 'with_readme_section']

#: How often each rate of :class:`~flm_ros_common.interface.TopicSpec` publishes.
_RATE_TEXT = {
    'sample': 'one per sample (1 kHz)',
    'optional': 'one per sample with publish_internals on (off by default)',
    'clock': 'one per clock_decimation samples (10: 100 Hz at 1 kHz)',
    'live': 'live_rate (20 per sim s)',
    'event': 'at start, on change, and by period',
    'tap': f'one per TAP_BATCH samples ({TAP_BATCH}: {1000 // TAP_BATCH} Hz at 1 kHz), and before '
           'each plant report',
}


def _qos_text(spec: QosSpec) -> str:
    reliability = 'reliable' if spec.reliable else 'best effort'
    durability = 'transient local' if spec.transient_local else 'volatile'
    return f'{reliability}, {durability}, keep last {spec.depth}'


def _route(spec: TopicSpec) -> str:
    return f"{', '.join(spec.publishers)} -> {', '.join(spec.readers)}"


#: (topic, type, publisher -> subscribers, content and units, rate, QoS): the contract's topics
#: (:data:`~flm_ros_common.interface.TOPIC_SPECS`), then what the rig adds beside them.
TOPIC_ROWS = [
    *((spec.name, spec.type, _route(spec), spec.content, _RATE_TEXT[spec.rate], _qos_text(QOS[spec.qos]))
      for spec in TOPIC_SPECS.values()),
    ('flm/live/<name>', 'sensor_msgs/msg/JointState', 'plant, controller, observer -> '
     'live_view, RViz', 'copy of flm/<name> (each per-sample or optional topic above): the samples '
     'opening each 1/live_rate of sim time, same bytes; not recorded', _RATE_TEXT['live'],
     _qos_text(QOS['live'])),
    (SCENE_TOPIC, SCENE_TYPE, 'recorder -> the bag (not the graph; replay publishes it)',
     'the rig drawn from the URDF at a state: each visual a CUBE/CYLINDER marker in base_link, '
     'the link bent by alpha (a beam: on the deflected shape of flm/live/link_shape); for the 3D '
     'view of a bag (Foxglove, RViz)',
     'scene_rate (20 per sim s) of flm/joint_states', 'written, not published'),
    ('/parameter_events', 'rcl_interfaces/msg/ParameterEvent', 'rclpy -> recorder',
     'every parameter change on the graph', 'on change', 'ROS default for parameter events'),
]


def topic_table() -> str:
    """Markdown table of every topic."""
    lines = ['| topic | type | from -> to | content, units | rate | QoS |',
             '|---|---|---|---|---|---|']
    for row in TOPIC_ROWS:
        lines.append('| ' + ' | '.join(f'`{row[0]}`' if i == 0 else row[i]
                                        for i in range(len(row))) + ' |')
    return '\n'.join(lines)


def _default_text(spec: ParameterSpec) -> str:
    value = spec.default
    if isinstance(value, bool):
        return 'true' if value else 'false'
    if isinstance(value, list):
        return '[' + ', '.join(f'{v:g}' for v in value) + ']'
    if isinstance(value, float):
        return f'{value:g}'
    return f'{value}'


def parameter_table(specs: SpecTable) -> str:
    """Markdown table of parameters: name, default, allowed values, meaning, live or read-only."""
    lines = ['| parameter | default | allowed | meaning | live |', '|---|---|---|---|---|']
    for spec in specs:
        live = 'read-only' if spec.read_only else 'yes'
        lines.append(f'| `{spec.name}` | `{_default_text(spec)}` | {spec.range_text()} | '
                     f'{spec.description} | {live} |')
    return '\n'.join(lines)


def node_spec_tables() -> list[tuple[str, SpecTable]]:
    """``(title, specs)`` for each node whose specs can be imported here."""
    tables = [('plant_node (paper preset defaults)', plant_node_specs('paper'))]
    bench = plant_specs('bench')
    changed = SpecTable([s for s in bench if s.default != plant_specs('paper')[s.name].default])
    tables.append(('plant_node: what the bench preset changes', changed))
    tables.append(('csmc_node and ismc_node', CONTROLLER_SPECS + REFERENCE_SPECS + CONTROLLER_NODE_SPECS))
    tables.append(('dcsmc_node and dismc_node (those of csmc_node and ismc_node, plus)', DAMPING_SPECS))
    tables.append(('observer_node (plus the nominal model: the physical parameters of csmc_node)',
                   OBSERVER_SPECS + OBSERVER_NODE_SPECS))
    return tables


def descriptor_table(parameters) -> str:
    """Markdown table of a ``{name: (default, ParameterDescriptor)}`` mapping (recorder, replay,
    live_view).
    """
    lines = ['| parameter | default | meaning | live |', '|---|---|---|---|']
    for name, (default, descriptor) in parameters.items():
        if hasattr(default, 'name') and not isinstance(default, str):  # declared by type only
            shown = 'unset'
        else:
            shown = default if isinstance(default, str) else f'{default!r}'
        live = 'read-only' if descriptor.read_only else 'yes'
        lines.append(f'| `{name}` | `{shown}` | {descriptor.description} | {live} |')
    return '\n'.join(lines)


def render() -> str:
    """The whole of docs/reference.md."""
    parts = ['# Topic and parameter reference', '',
             'Generated by `python -m flm_tools.reference_docs` from the code; do not edit by hand.',
             'Topic names are relative (`flm/...` resolves to `/flm/...` in the root namespace;',
             '`--ros-args -r __ns:=/rig2` moves a whole rig). Every node also has `use_sim_time`',
             '(controllers default to true).', '', '## Topics', '', topic_table(), '']
    for title, specs in node_spec_tables():
        parts += [f'## Parameters: {title}', '', parameter_table(specs), '']
    for node, parameters in (('recorder', recorder.PARAMETERS), ('replay', replay.PARAMETERS),
                             ('live_view', live_view.PARAMETERS)):
        parts += [f'## Parameters: {node}', '', descriptor_table(parameters), '']
    return '\n'.join(parts)


def readme_section() -> str:
    """The README's copy: :func:`render` without its title, headings one level down."""
    body = render().split('\n', 2)[2]
    return body.replace('\n## ', '\n### ').strip('\n')


def with_readme_section(readme: str) -> str:
    """``readme`` with the text between the reference markers replaced by :func:`readme_section`."""
    start, end = '<!-- reference:start -->', '<!-- reference:end -->'
    head, rest = readme.split(start, 1)
    _, tail = rest.split(end, 1)
    return f'{head}{start}\n{readme_section()}\n{end}{tail}'


if __name__ == '__main__':
    import sys

    if sys.argv[1:] == ['--readme']:
        from pathlib import Path

        readme = Path(__file__).resolve().parents[3] / 'README.md'
        readme.write_text(with_readme_section(readme.read_text()))
        raise SystemExit(0)
    print(render(), end='')

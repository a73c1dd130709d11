"""The health of a recorded run: the plant's and the recorder's counters, the rig's integrity and
the realtime accounting, from ``/diagnostics`` and the bag's metadata.

The last ``/diagnostics`` report of the bag's own plant gives its counters (``watchdog_trips``,
``late_commands``, ``missing_commands``, ``rejected_commands``, ``saturated_samples``,
``interlock_trips``, ... as the plant names them, counted since the plant started); the
recorder's own report (or its closing metadata) gives the drops it saw. :func:`rig_integrity`
says what shows that a bag is not one plant driven by one controller, and
:func:`realtime_accounting` how a realtime run kept its clock. Part of :mod:`flm_tools.analysis`.

This module has no rclpy import.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass

from flm_core.errors import BagError
from flm_tools.bag import BagMessage, decode

__all__ = [
    'PLANT_COUNTERS',
    'RECORDER_COUNTERS',
    'CONTROLLER_MARKERS',
    'RealtimeAccounting',
    'collect_counters',
    'own_plant_status',
    'realtime_accounting',
    'rig_integrity',
]

#: Plant counters reported by ``flm analyze`` (the plant's ``/diagnostics`` keys).
PLANT_COUNTERS = ('watchdog_trips', 'late_commands', 'missing_commands', 'rejected_commands',
                  'saturated_samples', 'interlock_trips', 'controller_conflicts')
#: The recorder's drop counters (``/diagnostics`` and its ``flm_recorder_summary`` metadata).
RECORDER_COUNTERS = ('lost_events', 'stamp_gaps')
#: A controller node is recognised by parameters only the sliding-mode nodes declare.
CONTROLLER_MARKERS = ('switching_gain', 'lambda')


def _number(text: str):
    try:
        return int(text)
    except ValueError:
        pass
    try:
        return float(text)
    except ValueError:
        lowered = text.strip().lower()
        if lowered in ('true', 'false'):
            return lowered == 'true'
        return text


def own_plant_status(name: str, plant_node: str = '') -> bool:
    """Whether /diagnostics status ``name`` is the report of this bag's plant ``plant_node``.

    /diagnostics is one global topic: with two rigs on a graph (``-r __ns:=/rig2``) each bag
    holds both plants' reports. They carry the node's full name (``/rig2/plant_node: plant``);
    the bag's own plant is known from its namespaced ``flm/node_parameters`` snapshot. Without
    a snapshot (or in a bag of before full names) any plant's report is taken.
    """
    node = name.split(':')[0].strip()
    if not (name.endswith(': plant') or 'plant' in node):
        return False
    if not plant_node or not node.startswith('/'):
        return True
    return node == plant_node


def rig_integrity(parameters: Mapping[str, dict], counters: Mapping[str, object]) -> str:
    """What in a bag says its rig was not one plant driven by one controller ('' if nothing).

    Two controllers show as two controller configurations on the rig's ``flm/node_parameters``,
    or as the plant's ``controller_conflicts`` count (it latched 0 V). Another /clock publisher
    (a second plant, a replay) shows as the plant's ``clock_publishers`` above 1 in its last
    report.
    """
    controllers = sorted(node for node, values in parameters.items()
                         if all(name in values for name in CONTROLLER_MARKERS))
    conflicts = counters.get('controller_conflicts', 0)
    publishers = str(counters.get('command_publishers', '') or '')
    clocks = counters.get('clock_publishers', 1)
    problems = []
    if isinstance(clocks, int) and clocks > 1:
        problems.append(f'the plant reported {clocks} /clock publishers on its graph '
                        '(another plant or a replay): the run did not own its sim time')
    if len(controllers) >= 2 or (isinstance(conflicts, int) and conflicts > 0):
        names = sorted(set(controllers) | {n for n in publishers.split(',') if n})
        problems.append(f"{max(len(names), 2)} controllers drove one plant ({', '.join(names)}); "
                        f'controller_conflicts={conflicts}: the samples are not one controller\'s '
                        'run')
    return '; '.join(problems)


def collect_counters(diagnostics: list[BagMessage], metadata, start: int, bad_states: int,
                     plant_node: str = '') -> dict:
    """The counters of :attr:`flm_tools.analysis.RunRecord.counters`.

    Parameters
    ----------
    diagnostics : list of BagMessage
        The bag's ``/diagnostics`` messages.
    metadata : iterable of (str, mapping)
        The bag's metadata records (the recorder's ``flm_recorder_summary``).
    start : int
        Log time (ns) the analysed run starts: the plant's last report from then on counts.
    bad_states : int
        States that did not decode (``malformed_states``).
    plant_node : str
        The bag's own plant (see :func:`own_plant_status`).
    """
    found: dict[str, object] = {}
    plant_values: dict[str, str] = {}
    recorder_values: dict[str, str] = {}
    for message in diagnostics:
        try:
            array = decode(message)
        except BagError:
            continue
        for status in array.status:
            name = str(status.name)
            values = {str(kv.key): str(kv.value) for kv in status.values}
            if own_plant_status(name, plant_node):
                if message.log_time >= start or not plant_values:
                    plant_values = values
            elif name.startswith('recorder'):
                recorder_values = values
    for name, values in metadata:
        if name == 'flm_recorder_summary':
            recorder_values = dict(values)
    for key in PLANT_COUNTERS:
        if key in plant_values:
            found[key] = _number(plant_values[key])
    for key, value in plant_values.items():
        if key not in found and key not in ('sim_time', 'loop_rate'):
            found[key] = _number(value)
    for key in RECORDER_COUNTERS:
        if key in recorder_values:
            found[f'recorder_{key}'] = _number(recorder_values[key])
    if bad_states:
        found['malformed_states'] = bad_states
    return found


# --------------------------------------------------------------------------------------------
# Realtime accounting (the plant's timing keys on /diagnostics)


@dataclass
class RealtimeAccounting:
    """How a realtime run kept its clock, from the plant's last ``/diagnostics`` counters.

    Attributes
    ----------
    samples : int
        Samples the realtime clock stepped.
    on_time, late, missing, held : int
        Samples that applied their own command, the previous sample's, an older one or none, and
        0 V held by the watchdog.
    overruns : int
        Ticks the plant itself could not make (its timer ran more than a period late).
    drift : float
        Sim time minus wall time (s) over the clock's running time.
    histogram : list of (str, int)
        State->command latency bins (``'<=250us'``, ..., ``'>5000us'``) and their counts.
    latency_max_ms : float
        Slowest first answer to a sample.
    """

    samples: int
    on_time: int
    late: int
    missing: int
    held: int
    overruns: int
    drift: float
    histogram: list
    latency_max_ms: float

    @property
    def consistent(self) -> bool:
        """Every sample counted once: ``on_time + late + missing + held == samples``."""
        return self.on_time + self.late + self.missing + self.held == self.samples

    @property
    def late_fraction(self) -> float:
        """``(late + missing) / samples`` (NaN without samples)."""
        return (self.late + self.missing) / self.samples if self.samples else math.nan

    def lines(self) -> list[str]:
        """The section ``flm analyze`` prints."""
        share = (lambda n: f'{100 * n / self.samples:.2f} %') if self.samples else (lambda n: '-')
        out = [f'realtime: {self.samples} samples: on time {self.on_time} ({share(self.on_time)}), '
               f'late {self.late} ({share(self.late)}), missing {self.missing} '
               f'({share(self.missing)}), held by the watchdog {self.held}'
               + ('' if self.consistent else '  (counts do not add up: plant report inconsistent)'),
               f'  overruns {self.overruns} (ticks the plant could not make), drift '
               f'{1e3 * self.drift:+.3f} ms (sim - wall)']
        answered = sum(count for _, count in self.histogram)
        if answered:
            out.append('  state->command latency: ' + '  '.join(
                f'{label} {count}' for label, count in self.histogram if count)
                + f'  (max {self.latency_max_ms:.3f} ms, {answered} answers)')
        return out


def realtime_accounting(counters: Mapping) -> RealtimeAccounting | None:
    """The realtime accounting of a run's plant counters (:attr:`flm_tools.analysis.RunRecord.counters`).

    Returns ``None`` for a plant that did not report it (a lockstep run, or an older plant).
    """
    if not counters.get('realtime_samples'):
        return None
    histogram = []
    for key, value in counters.items():
        if key.startswith('latency_le_') and key.endswith('us'):
            histogram.append((int(key[11:-2]), f'<={key[11:]}', int(value)))
        elif key.startswith('latency_over_') and key.endswith('us'):
            histogram.append((math.inf, f'>{key[13:]}', int(value)))
    histogram.sort(key=lambda item: item[0])

    def count(key: str) -> int:
        return int(counters.get(key, 0))

    return RealtimeAccounting(
        samples=count('realtime_samples'), on_time=count('on_time_commands'),
        late=count('late_commands'), missing=count('missing_commands'),
        held=count('watchdog_samples'), overruns=count('overruns'),
        drift=float(counters.get('drift', math.nan)),
        histogram=[(label, n) for _, label, n in histogram],
        latency_max_ms=float(counters.get('latency_max_ms', math.nan)))

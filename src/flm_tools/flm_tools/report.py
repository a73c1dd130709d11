"""``report.md``: the Table 3 comparison, the metrics of every run, the settings and the figures.

Shared by ``flm table --ros`` and ``flm table --extended --ros`` (runs read back from their MCAP
bags) and ``flm table --offline`` (simulated runs): the caller passes the table already rendered as
Markdown (``flm_core.table3``'s or ``flm_core.extended``'s renderer), the result objects
(:class:`~flm_core.simulation.SimulationResult` or the analysis results with the same fields)
and the PNG files of :func:`flm_tools.plots.write_figures`. Images are linked relative to the
report, so the directory can be moved or zipped as a whole.

This module has no rclpy or matplotlib import.
"""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from datetime import datetime
from pathlib import Path

from flm_core.laws import CONTROLLER_LABELS
from flm_core.metrics import METRIC_NAMES

__all__ = ['CONTROLLER_LABELS', 'RunEntry', 'SETTINGS_SHOWN', 'TABLE_HEADING', 'run_label', 'run_stem',
           'write_report', 'render_report']


#: Heading of the table section of a report of the paper's cases.
TABLE_HEADING = 'Table 3: RMS tracking error'

#: Settings listed in the report (when the results carry them), in this order.
SETTINGS_SHOWN = ('duration', 'rate', 'law', 'switching_gain', 'lambda', 'exponent', 'switching',
                  'preset', 'initial_state', 'disturbance.amplitude', 'disturbance.frequency',
                  'reference.type', 'feedback')


@dataclass
class RunEntry:
    """Where one run came from, for the report's list of runs.

    Parameters
    ----------
    label : str
        E.g. ``'I-SMC with disturbance'``.
    bag : Path, optional
        Its MCAP bag (ROS runs).
    wall_time : float, optional
        Seconds the run took.
    note : str
        Anything else worth a word (e.g. ``'lockstep, ROS_DOMAIN_ID 42'``).
    """

    label: str
    bag: Path | None = None
    wall_time: float | None = None
    note: str = ''


def _fmt(value) -> str:
    if isinstance(value, bool):
        return 'true' if value else 'false'
    if isinstance(value, float):
        return f'{value:.6g}'
    if isinstance(value, (list, tuple)):
        return '[' + ', '.join(_fmt(v) for v in value) + ']'
    return str(value)


def _size(path: Path) -> str:
    try:
        size = path.stat().st_size
    except OSError:
        return 'missing'
    for unit in ('B', 'KiB', 'MiB', 'GiB'):
        if size < 1024 or unit == 'GiB':
            return f'{size:.0f} {unit}' if unit == 'B' else f'{size:.1f} {unit}'
        size /= 1024
    return ''


def _relative(path: Path, base: Path) -> str:
    return Path(os.path.relpath(Path(path).resolve(), base.resolve())).as_posix()


def _disturbed(result) -> bool:
    return bool((result.settings or {}).get('disturbance.enabled', False))


def run_label(result) -> str:
    """``'I-SMC with disturbance'`` and the like, for titles and headings.

    A run that fed back an observer's estimate (setting ``feedback`` = ``observer``) says which:
    ``'D-ISMC with disturbance, kalman observer'``.
    """
    settings = result.settings or {}
    name = CONTROLLER_LABELS.get(result.controller, result.controller)
    label = f"{name} {'with' if _disturbed(result) else 'without'} disturbance"
    if settings.get('feedback') == 'observer':
        label += f", {settings.get('observer.type', 'state')} observer"
    return label


def run_stem(result) -> str:
    """File-name stem of a run: ``ismc_disturbance`` or ``ismc_nominal``."""
    return f"{result.controller}_{'disturbance' if _disturbed(result) else 'nominal'}"


_label = run_label


def _metrics_table(results: Sequence) -> list[str]:
    names = list(METRIC_NAMES)
    lines = ['| run | ' + ' | '.join(f'`{n}`' for n in names) + ' |',
             '|---|' + '---:|' * len(names)]
    for result in results:
        metrics = getattr(result, 'metrics', None) or {}
        cells = [f'{metrics[n]:.6g}' if n in metrics else '' for n in names]
        lines.append(f'| {_label(result)} | ' + ' | '.join(cells) + ' |')
    lines.append('')
    lines += [f'- `{name}`: {meaning}' for name, meaning in METRIC_NAMES.items()]
    return lines


def _settings_table(results: Sequence) -> list[str]:
    if not results:
        return []
    shown = [name for name in SETTINGS_SHOWN if any(name in (r.settings or {}) for r in results)]
    if not shown:
        return []
    values = {name: [_fmt((r.settings or {}).get(name, '')) for r in results] for name in shown}
    lines = ['| setting | ' + ' | '.join(_label(r) for r in results) + ' |',
             '|---|' + '---|' * len(results)]
    for name in shown:
        cells = values[name]
        lines.append(f'| `{name}` | ' + ' | '.join(cells) + ' |')
    return lines


def render_report(*, title: str, source: str, table_markdown: str, results: Sequence = (),
                  figures: Mapping[str, Path] | None = None, runs: Sequence[RunEntry] = (),
                  command: str | None = None, notes: Sequence[str] = (), base: Path = Path('.'),
                  now: datetime | None = None, table_heading: str = TABLE_HEADING,
                  headings: Mapping[str, str] | None = None) -> str:
    """The report's Markdown text (see :func:`write_report` for the parameters)."""
    now = now or datetime.now().astimezone()
    lines = [f'# {title}', '', f'{source}', '']
    if command:
        lines += [f'Produced by `{command}` on {now.strftime("%Y-%m-%d %H:%M %Z").strip()}.', '']
    lines += [f'## {table_heading}', '', table_markdown.strip(), '']
    if results:
        lines += ['## Metrics of every run', '', *_metrics_table(results), '']
        settings = _settings_table(results)
        if settings:
            lines += ['## Settings', '', *settings, '']
    if runs:
        lines += ['## Runs', '', '| run | bag | size | wall time | note |', '|---|---|---:|---:|---|']
        for run in runs:
            bag = f'[`{_relative(run.bag, base)}`]({_relative(run.bag, base)})' if run.bag else ''
            size = _size(Path(run.bag)) if run.bag else ''
            wall = f'{run.wall_time:.1f} s' if run.wall_time is not None else ''
            lines.append(f'| {run.label} | {bag} | {size} | {wall} | {run.note} |')
        lines.append('')
    if notes:
        lines += ['## Notes', '', *[f'- {note}' for note in notes], '']
    if figures:
        lines += ['## Figures', '']
        # Group by run: names are <stem>_<kind>, in the order plots.figures_for made them.
        groups: dict[str, list[tuple[str, Path]]] = {}
        for name, path in figures.items():
            stem, _, kind = name.rpartition('_')
            groups.setdefault(stem or name, []).append((kind or name, Path(path)))
        labels = {}
        for result in results:
            labels.setdefault(run_stem(result), _label(result))
        labels.update(headings or {})
        for stem, items in groups.items():
            base_stem = stem if stem in labels else stem.split('-')[0]
            heading = labels.get(base_stem, stem)
            if stem != base_stem:
                heading += f' ({stem.split("-", 1)[1]})'
            lines += [f'### {heading}', '']
            for kind, path in items:
                lines += [f'![{heading}: {kind}]({_relative(path, base)})', '']
    return '\n'.join(lines).rstrip() + '\n'


def write_report(out_dir: str | os.PathLike[str], *, title: str, source: str, table_markdown: str,
                 results: Sequence = (), figures: Mapping[str, Path] | None = None,
                 runs: Sequence[RunEntry] = (), command: str | None = None,
                 notes: Sequence[str] = (), name: str = 'report.md',
                 table_heading: str = TABLE_HEADING, headings: Mapping[str, str] | None = None,
                 ) -> Path:
    """Write ``<out_dir>/report.md``.

    Parameters
    ----------
    out_dir : path
        Directory of the report (created); figure and bag links are relative to it.
    title : str
        First heading.
    source : str
        One paragraph saying where the numbers come from (ROS bags or offline simulation).
    table_markdown : str
        The Table 3 comparison, already rendered as Markdown.
    results : sequence
        Result objects (``controller``, ``settings``, ``metrics``...), one per run.
    figures : mapping, optional
        ``{name: png path}`` from :func:`flm_tools.plots.write_figures`.
    runs : sequence of RunEntry
        Bags and wall times (ROS runs).
    command : str, optional
        The command line that produced the report.
    notes : sequence of str
        Extra bullet points.
    name : str
        File name.
    table_heading : str
        Heading of the table's section (``'Table 3: RMS tracking error'``).
    headings : mapping, optional
        ``{figure stem: heading}`` for figures whose names are not ``<run_stem>_<kind>``
        (e.g. those of :func:`flm_tools.plots.plot_extended`).

    Returns
    -------
    Path
        The report written.
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    path = out / name
    text = render_report(title=title, source=source, table_markdown=table_markdown, results=results,
                         figures=figures, runs=runs, command=command, notes=notes, base=out,
                         table_heading=table_heading, headings=headings)
    path.write_text(text)
    return path

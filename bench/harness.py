"""Shared machinery of the benchmark figures: context, repeats, rows and the results files."""

from __future__ import annotations

import contextlib
import fcntl
import json
import math
import os
import platform
import statistics
import sys
import tempfile
import time
from collections.abc import Callable, Iterable
from dataclasses import asdict, dataclass, field
from pathlib import Path

#: Lock files shared with the test suite's domain leases (tests/rosutil.py), so a bench run and a
#: pytest session on the same machine never share a ROS domain.
DOMAIN_LOCK_DIR = Path(os.environ.get('FLM_DOMAIN_LOCK_DIR', '/tmp/flm-ros-domains'))
DEFAULT_DOMAIN_IDS = range(110, 233)


@dataclass
class Row:
    """One line of bench/results.md.

    ``ratio`` is oriented so that larger is better for us (baseline time / our time, or our rate /
    baseline rate); ``met`` is None when there is no goal or nothing of ours to compare yet.
    """

    figure: str
    ours: float | None
    baseline: float | None
    unit: str
    ratio: float | None
    goal: str
    met: bool | None
    bound: str = ''
    details: dict = field(default_factory=dict)

    def cells(self) -> list[str]:
        return [self.figure, _fmt(self.ours, self.unit), _fmt(self.baseline, self.unit),
                '' if self.ratio is None else f'{self.ratio:.3g}x', self.goal,
                {True: 'yes', False: '**no**', None: 'n/a'}[self.met]]


def _fmt(value, unit: str) -> str:
    if value is None:
        return 'not yet'
    if isinstance(value, float) and (abs(value) >= 1e4 or abs(value) < 1e-2):
        return f'{value:.3g} {unit}'
    return f'{value:.4g} {unit}'


def median(values: Iterable[float]) -> float:
    return float(statistics.median(list(values)))


@dataclass
class Timing:
    """Wall and CPU seconds of one call."""

    wall: float
    cpu: float
    value: object = None


def timed(fn: Callable[[], object]) -> Timing:
    cpu = time.process_time()
    wall = time.perf_counter()
    value = fn()
    return Timing(time.perf_counter() - wall, time.process_time() - cpu, value)


def interleaved(repeats: int, ours: Callable[[], object], baseline: Callable[[], object],
                ) -> tuple[list[Timing], list[Timing]]:
    """Run ours, baseline, ours, baseline, ... so both see the same machine load."""
    mine, theirs = [], []
    for _ in range(repeats):
        mine.append(timed(ours))
        theirs.append(timed(baseline))
    return mine, theirs


class DomainLease:
    """A ROS_DOMAIN_ID held with an exclusive lock file (the test suite's protocol)."""

    def __init__(self, ids: Iterable[int]) -> None:
        DOMAIN_LOCK_DIR.mkdir(parents=True, exist_ok=True)
        for domain_id in ids:
            fd = os.open(DOMAIN_LOCK_DIR / f'{domain_id}.lock', os.O_RDWR | os.O_CREAT, 0o666)
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except OSError:
                os.close(fd)
                continue
            self.domain_id, self._fd = domain_id, fd
            return
        raise RuntimeError(f'no free ROS domain among {list(ids)}')

    def release(self) -> None:
        with contextlib.suppress(OSError):
            fcntl.flock(self._fd, fcntl.LOCK_UN)
            os.close(self._fd)


@dataclass
class Context:
    """What a figure gets: repeat count, quick mode, a scratch dir and the ROS environment."""

    repeats: int = 5
    quick: bool = False
    scratch: Path = field(default_factory=lambda: Path(tempfile.mkdtemp(prefix='flm-bench-')))
    domain_ids: tuple = tuple(DEFAULT_DOMAIN_IDS)
    #: Results one figure leaves for a later one (figure 7 takes figure 6's peak RSS), by key.
    cache: dict = field(default_factory=dict)
    _lease: DomainLease | None = None

    def ros_env(self) -> dict[str, str]:
        """Environment for ROS processes: a leased domain, localhost discovery, private ROS_HOME."""
        if self._lease is None:
            self._lease = DomainLease(self.domain_ids)
        env = dict(os.environ)
        for name in ('ROS_LOCALHOST_ONLY', 'ROS_STATIC_PEERS', 'FASTRTPS_DEFAULT_PROFILES_FILE'):
            env.pop(name, None)
        prefix = sys.prefix
        parts = [p for p in env.get('AMENT_PREFIX_PATH', '').split(os.pathsep) if p and p != prefix]
        env.update({
            'ROS_DOMAIN_ID': str(self._lease.domain_id),
            'ROS_AUTOMATIC_DISCOVERY_RANGE': 'LOCALHOST',
            'RMW_IMPLEMENTATION': env.get('RMW_IMPLEMENTATION', 'rmw_fastrtps_cpp'),
            'ROS_HOME': str(self.scratch / 'ros_home'),
            'AMENT_PREFIX_PATH': os.pathsep.join([prefix, *parts]),
        })
        return env

    def close(self) -> None:
        if self._lease is not None:
            self._lease.release()
            self._lease = None


def load_average() -> float:
    """The 1-minute load average (NaN where unknown)."""
    return os.getloadavg()[0] if hasattr(os, 'getloadavg') else math.nan


def cpu_times() -> tuple[int, int]:
    """``(stolen, total)`` CPU time of the machine since boot, in jiffies (``/proc/stat``; (0, 0)
    where it is missing): ``stolen`` is what the hypervisor ran elsewhere while this VM wanted
    the CPU.
    """
    try:
        with open('/proc/stat') as stat:
            fields = [int(v) for v in stat.readline().split()[1:9]]
    except (OSError, ValueError):
        return 0, 0
    return fields[7], sum(fields)


class StealMeter:
    """The share of the machine's CPU time stolen by the hypervisor since the meter started.

    On a VM a stolen burst stops every process of the rig at once, for as long as a 1 kHz
    deadline or longer (a bare 0.5 ms sleep loop on the project's machine, 2026-12-24 18:05 UTC:
    856 gaps over 3 ms in 60 s, the longest 25.6 ms, `vmstat`'s steal 7-19 % with the machine
    otherwise idle), so the realtime and `make run` figures print it beside their windows.
    """

    def __init__(self) -> None:
        self._start = cpu_times()

    def share(self) -> float:
        """Stolen over total CPU time since the start (NaN where the kernel does not say)."""
        stolen, total = cpu_times()
        elapsed = total - self._start[1]
        return (stolen - self._start[0]) / elapsed if elapsed > 0 else math.nan


def machine() -> dict:
    load = os.getloadavg() if hasattr(os, 'getloadavg') else (math.nan,) * 3
    return {'python': platform.python_version(), 'cpus': os.cpu_count(), 'platform': platform.platform(),
            'load_average_at_start': [round(v, 2) for v in load],
            'blas_threads': os.environ.get('OPENBLAS_NUM_THREADS', 'default')}


def write_results(out_dir: Path, rows: list[Row], figures: list[dict], meta: dict) -> None:
    """Write results.md (table + what bounds each figure) and results.json."""
    out_dir.mkdir(parents=True, exist_ok=True)
    payload = {'meta': meta, 'figures': figures, 'rows': [asdict(r) for r in rows]}
    (out_dir / 'results.json').write_text(json.dumps(payload, indent=2, default=_json_default) + '\n')
    lines = ['# Benchmark results', '',
             f"Generated by `make bench` (`python bench/run.py`) on {meta['date']}: "
             f"{meta['machine']['cpus']} CPUs, load average {meta['machine']['load_average_at_start']} "
             f"at start, {meta['repeats']} repeats per figure (medians; each ratio against a baseline "
             f"measured in the same run, interleaved), total {meta['total_seconds']:.0f} s"
             + (' **(quick mode: shortened horizons, not the official figures)**' if meta['quick'] else '')
             + '.' + _merged_note(figures, meta), '',
             '| figure | ours | baseline | ratio | goal | met? |',
             '| --- | --- | --- | --- | --- | --- |']
    lines += ['| ' + ' | '.join(r.cells()) + ' |' for r in rows]
    lines += ['', 'Ratios are oriented so that larger is better for us (baseline time / our time, or our '
              'rate / the baseline rate).', '', '## What bounds each figure', '']
    for r in rows:
        if r.bound:
            lines += [f'**{r.figure}.** {r.bound}{_load_note(r, meta)}', '']
    lines += ['## How each figure is measured', '']
    for f in figures:
        when = f", measured {f['date']}" if f.get('date') and f.get('date') != meta['date'] else ''
        lines += [f"**{f['title']}** ({f['seconds']:.0f} s{when}). {f.get('method', '')}", '']
        if f.get('error'):
            lines += [f"Failed: `{f['error']}`", '']
    (out_dir / 'results.md').write_text('\n'.join(lines).rstrip() + '\n')


def _merged_note(figures: list[dict], meta: dict) -> str:
    """Which figures were measured again later and merged in (``bench/run.py --merge``)."""
    later = [f"{f['name']} ({f['date']})" for f in figures
             if f.get('date') and f['date'] != meta['date']]
    return (' Measured again later and merged in (`bench/run.py --merge`; each such figure\'s load '
            'average is in its notes): ' + ', '.join(later) + '.') if later else ''


def _load_note(row: Row, meta: dict) -> str:
    """A warning when our process got much less than a core (a shared machine under load)."""
    wall, cpu = row.details.get('ours_wall_s'), row.details.get('ours_cpu_s')
    if not wall or not cpu:
        return ''
    share = median(cpu) / median(wall)
    if share >= 0.7:
        return ''
    load = meta['machine']['load_average_at_start']
    return (f' *Measured under load: our process had {100 * share:.0f} % of a core (median '
            f'{median(cpu):.2f} s CPU for {median(wall):.2f} s wall; load average {load[0]} at the '
            'start), so the wall times here are several times an idle run\'s; the ratios, measured '
            'interleaved, are less affected.*')


def merge_results(out_dir: Path, measured: dict[str, list[Row]], figures: list[dict],
                  ) -> tuple[list[Row], list[dict], dict]:
    """The rows, figures and meta of ``out_dir/results.json`` with the figures just measured
    (``measured``: rows by figure name) in place of their old entries; a figure new to the file
    goes where :data:`bench.figures.FIGURES` lists it.

    The file's rows are in figure order; a row belongs to the figure whose title (up to a
    parenthesis) it starts with or whose title's words before a colon are its own (make run's),
    or else to the figure of the row before it (some figures name their rows otherwise). The
    page's meta (date, machine, total time) stays the full run's; each merged figure carries its
    own ``date``.
    """
    from bench.figures import FIGURES

    payload = json.loads((out_dir / 'results.json').read_text())
    old = {f['name']: f for f in payload['figures']}
    old_rows: dict[str, list[Row]] = {name: [] for name in old}
    owner = payload['figures'][0]['name']
    for r in (Row(**r) for r in payload['rows']):
        matches = [f for f in payload['figures'] if _belongs(r.figure, f['title'])]
        if matches:
            owner = max(matches, key=lambda f: len(f['title']))['name']
        old_rows[owner].append(r)
    order = list(old)
    new = {f['name']: f for f in figures}
    for name in new:
        if name not in order:
            later = [n for n in FIGURES[FIGURES.index(name) + 1:] if n in order]
            order.insert(order.index(later[0]) if later else len(order), name)
    merged_figures = [new.get(name) or old[name] for name in order]
    merged_rows = [r for name in order
                   for r in (measured.get(name, []) if name in new else old_rows[name])]
    return merged_rows, merged_figures, payload['meta']


def _stem(title: str) -> str:
    return title.split(' (')[0]


def _belongs(row: str, title: str) -> bool:
    """Whether a row labelled ``row`` is one of the figure titled ``title`` (see :func:`merge_results`)."""
    return row.startswith(_stem(title)) or (':' in title and row.split(':')[0] == title.split(':')[0])


def render(out_dir: Path) -> None:
    """Rewrite results.md from results.json (after a change to the page layout)."""
    payload = json.loads((out_dir / 'results.json').read_text())
    rows = [Row(**r) for r in payload['rows']]
    write_results(out_dir, rows, payload['figures'], payload['meta'])


def _json_default(value):
    if hasattr(value, 'tolist'):
        return value.tolist()
    if isinstance(value, Path):
        return str(value)
    raise TypeError(f'cannot serialise {type(value).__name__}')

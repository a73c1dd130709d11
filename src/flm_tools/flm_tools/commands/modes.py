"""``flm modes``: the beam link's natural frequencies, hub locked and hub free, against the exact ones."""

from __future__ import annotations

import json
import math

from flm_core.beam import (
    BEAM_SPECS,
    MAX_MODES,
    exact_hub_beam_frequencies,
    mode_table,
    natural_frequencies,
)
from flm_core.errors import FlmParameterError
from flm_core.model import PHYSICAL_SPECS, FlexibleLinkParameters, coefficients
from flm_core.parameters import parse_value

HELP = ("the beam link model's natural frequencies (hub locked, hub free) for N modes, "
        'against the exact hub-beam frequency equation')

#: The options that set a beam setting, with the setting's name.
_BEAM_OPTIONS = (('modes', 'link_modes'), ('modal_damping', 'modal_damping'),
                 ('gauge_position', 'gauge_position'))


def add_arguments(parser) -> None:
    """Add the ``flm modes`` options (numbers parsed by their specs, so a bad one is one line)."""
    spec = BEAM_SPECS['link_modes']
    parser.add_argument('--modes', default=str(spec.default), metavar='N',
                        help=f'bending modes N, {spec.range_text()} (default {spec.default})')
    parser.add_argument('--modal-damping', default='0.0', metavar='ZETA',
                        help=f"damping ratio of every mode, {BEAM_SPECS['modal_damping'].range_text()} "
                             '(default 0)')
    parser.add_argument('--gauge-position', default='0.0', metavar='X',
                        help='strain gauge position from the hub (m), in [0, link_length) (default 0, '
                             'the root)')
    parser.add_argument('--set', dest='overrides', action='append', default=[], metavar='NAME=VALUE',
                        help='a physical parameter, e.g. k_stiff=1.5')
    parser.add_argument('--convergence', action='store_true',
                        help='instead: the first four hub-free frequencies for N = 1..8 against the '
                             'exact ones (how many modes a frequency needs)')
    out = parser.add_mutually_exclusive_group()
    out.add_argument('--json', action='store_true', help='print one JSON object')
    out.add_argument('--markdown', action='store_true', help='print the table as Markdown')


def _settings(args) -> tuple[FlexibleLinkParameters, dict]:
    beam = {}
    for option, name in _BEAM_OPTIONS:
        text = getattr(args, option)
        try:
            if name == 'gauge_position':
                # its range ends at link_length: flm_core.beam checks it once the link is known
                beam[name] = float(text)
            else:
                beam[name] = parse_value(BEAM_SPECS[name], text)
        except (FlmParameterError, ValueError) as error:
            why = error if isinstance(error, FlmParameterError) else 'is not a number'
            raise FlmParameterError(f"--{option.replace('_', '-')} {text}: {why}") from None
    physical = {}
    for item in args.overrides:
        name, sep, text = item.partition('=')
        if not sep:
            raise FlmParameterError(f'--set {item!r} must be NAME=VALUE')
        physical[name.strip()] = parse_value(PHYSICAL_SPECS[name.strip()], text)
    return FlexibleLinkParameters(**physical), beam


def _number(value: float):
    return None if math.isnan(value) else value


#: Modes the convergence table follows.
CONVERGENCE_MODES = 4


def _print_table(header: list[str], rows: list[list[str]], markdown: bool) -> None:
    if markdown:
        print('| ' + ' | '.join(header) + ' |')
        print('|' + '|'.join('---:' for _ in header) + '|')
        for row in rows:
            print('| ' + ' | '.join(row) + ' |')
        return
    widths = [max(len(text) for text in column) for column in zip(header, *rows)]
    for row in (header, *rows):
        print('  '.join(text.rjust(width) for text, width in zip(row, widths)).rstrip())


def _convergence(args, params: FlexibleLinkParameters) -> int:
    exact = exact_hub_beam_frequencies(params, CONVERGENCE_MODES)
    table = {n: natural_frequencies(params, n) for n in range(1, MAX_MODES + 1)}
    if args.json:
        print(json.dumps({'exact': exact.tolist(),
                          'hub_free': {str(n): values[:CONVERGENCE_MODES].tolist()
                                       for n, values in table.items()}}))
        return 0
    header = ['N'] + [item for i in range(1, CONVERGENCE_MODES + 1)
                      for item in (f'mode {i} (rad/s)', f'mode {i} error')]
    rows = [['exact'] + [item for value in exact for item in (f'{value:.6f}', '')]]
    for n, values in table.items():
        cells = [str(n)]
        for i in range(CONVERGENCE_MODES):
            cells += ([f'{values[i]:.6f}', f'{values[i] / exact[i] - 1.0:.2e}'] if i < n else ['', ''])
        rows.append(cells)
    print(f'hub-free frequencies of the assumed-modes beam against the exact equation, '
          f'{_parameters_text(params)}')
    _print_table(header, rows, args.markdown)
    return 0


def _parameters_text(params: FlexibleLinkParameters) -> str:
    changed = {name: value for name, value in params.as_dict().items()
               if value != PHYSICAL_SPECS[name].default}
    return ('Table 1' if not changed else
            'Table 1 with ' + ', '.join(f'{name}={value:g}' for name, value in changed.items()))


def run(args) -> int:
    """Run ``flm modes``."""
    params, beam = _settings(args)
    if args.convergence:
        return _convergence(args, params)
    rows = mode_table(params, beam['link_modes'], beam['modal_damping'], beam['gauge_position'])
    lumped_locked = math.sqrt(params.k_stiff / params.j_link)
    lumped_free = math.sqrt(coefficients(params).d)
    if args.json:
        print(json.dumps({**beam, 'lumped_hub_locked': lumped_locked, 'lumped_hub_free': lumped_free,
                          'modes': [{name: _number(value) if isinstance(value, float) else value
                                     for name, value in row._asdict().items()} for row in rows]}))
        return 0
    print(f"beam link, N = {beam['link_modes']} modes, modal damping {beam['modal_damping']:g}, "
          f"gauge at x = {beam['gauge_position']:g} m, {_parameters_text(params)}; frequencies in rad/s")
    print(f'lumped model: hub locked {lumped_locked:.6g}, hub free {lumped_free:.6g}')
    header = ['mode', 'hub locked', 'hub free', 'exact free', 'rel. error', 'damped', 'zeta', 'gauge/q']
    body = [[str(row.mode), f'{row.hub_locked:.6f}', f'{row.hub_free:.6f}', f'{row.hub_free_exact:.6f}',
             f'{row.relative_error:.3e}',
             '-' if math.isnan(row.damped_frequency) else f'{row.damped_frequency:.6f}',
             '-' if math.isnan(row.damping_ratio) else f'{row.damping_ratio:.5f}',
             f'{row.gauge_weight:.4f}'] for row in rows]
    _print_table(header, body, args.markdown)
    return 0

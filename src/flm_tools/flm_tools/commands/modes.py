"""``flm modes``: the beam link's natural frequencies, hub locked and hub free, against the exact ones."""

from __future__ import annotations

import json
import math

from flm_core.beam import BEAM_SPECS, mode_table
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
    parser.add_argument('--json', action='store_true', help='print one JSON object')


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


def run(args) -> int:
    """Run ``flm modes``."""
    params, beam = _settings(args)
    rows = mode_table(params, beam['link_modes'], beam['modal_damping'], beam['gauge_position'])
    lumped_locked = math.sqrt(params.k_stiff / params.j_link)
    lumped_free = math.sqrt(coefficients(params).d)
    if args.json:
        print(json.dumps({**beam, 'lumped_hub_locked': lumped_locked, 'lumped_hub_free': lumped_free,
                          'modes': [{name: _number(value) if isinstance(value, float) else value
                                     for name, value in row._asdict().items()} for row in rows]}))
        return 0
    print(f"beam link, N = {beam['link_modes']} modes, modal damping {beam['modal_damping']:g}, "
          f"gauge at x = {beam['gauge_position']:g} m; frequencies in rad/s")
    print(f'lumped model: hub locked {lumped_locked:.6g}, hub free {lumped_free:.6g}')
    print(f"{'mode':>4}  {'hub locked':>12}  {'hub free':>12}  {'exact free':>12}  {'rel. error':>10}  "
          f"{'damped':>12}  {'zeta':>8}  {'gauge/q':>9}")
    for row in rows:
        damped = '-' if math.isnan(row.damped_frequency) else f'{row.damped_frequency:12.6f}'
        zeta = '-' if math.isnan(row.damping_ratio) else f'{row.damping_ratio:8.5f}'
        print(f'{row.mode:>4}  {row.hub_locked:12.6f}  {row.hub_free:12.6f}  {row.hub_free_exact:12.6f}'
              f'  {row.relative_error:10.3e}  {damped:>12}  {zeta:>8}  {row.gauge_weight:9.4f}')
    return 0

"""Fault: ``flm sim`` asked for a run that cannot fit in memory.

``flm sim --duration 100000`` is inside the duration's range but needs some 90 GB (every sample is
kept for the metrics). Promise: refused up front with one line naming the memory it would need and
the longest duration that fits, exit 2, and the process never grows (peak RSS measured); a run that
is allowed stays under the estimate the check makes.
"""

from __future__ import annotations

import subprocess
import sys

import pytest
import rosutil

from flm_tools.commands.sim import BYTES_PER_SAMPLE, check_memory

_PEAK = ('import resource, subprocess, sys\n'
         'done = subprocess.run(sys.argv[1:], capture_output=True, text=True)\n'
         'sys.stderr.write(done.stderr)\n'
         'print(done.returncode, resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss * 1024)\n')


def _run_with_peak(*args: str) -> tuple[int, int, str]:
    """``(exit code, peak RSS in bytes, stderr)`` of ``flm ARGS`` as a fresh process."""
    flm = str(rosutil.venv_executable('flm'))
    done = subprocess.run([sys.executable, '-c', _PEAK, flm, *args], capture_output=True, text=True,
                          timeout=300)
    code, peak = map(int, done.stdout.split())
    return code, peak, done.stderr


def test_a_run_too_big_for_memory_is_refused_up_front():
    code, peak, stderr = _run_with_peak('sim', '--duration', '100000')
    assert code == 2, stderr
    lines = stderr.strip().splitlines()
    assert len(lines) == 1 and 'Traceback' not in stderr, stderr
    assert lines[0].startswith('flm sim: error: --duration 100000 s at 1000 Hz is 100000000 samples '
                               'and needs about 90.1 GB of memory'), lines[0]
    assert 'at most' in lines[0] and 's at this rate' in lines[0]
    assert peak < 300 * 2**20, f'refusing took {peak / 2**20:.0f} MB'


def test_an_allowed_run_stays_under_the_estimate():
    code, peak, stderr = _run_with_peak('sim', '--duration', '120', '--json')
    assert code == 0, stderr
    estimate = check_memory({'duration': 120.0})
    assert peak < estimate, f'peak {peak / 2**20:.0f} MB above the estimate {estimate / 2**20:.0f} MB'
    # The estimate is not wildly pessimistic either: the samples' share is within 2x of it.
    assert estimate - 128 * 2**20 < 2 * (peak - 40 * 2**20), (peak, estimate)


@pytest.mark.parametrize(('available', 'allowed'), [(10 * 2**30, True), (200 * 2**20, False)])
def test_the_limit_follows_the_available_memory(available, allowed):
    settings = {'duration': 100.0, 'rate': 1000.0}
    if allowed:
        assert check_memory(settings, available) == 128 * 2**20 + 100_000 * BYTES_PER_SAMPLE
    else:
        with pytest.raises(ValueError, match=r'at most 84 s at this rate'):
            check_memory(settings, available)

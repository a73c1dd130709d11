"""The DDS transport of flm processes on one machine: UDP on the loopback, not shared memory.

With ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST`` (what the Makefile, the tests and ``flm run`` use)
rmw_fastrtps gives every participant Fast DDS's shared-memory transport beside UDP, whatever a
profile says, and two processes on one machine then talk through shared-memory ports. A process
killed with SIGKILL (or one that crashes) breaks those ports for the processes that outlive it,
in two ways seen here with Fast DDS 2.14.5, the version the Jazzy wheels carry:

* killed inside a push, it leaves the port's interprocess mutex locked. The plant killed at that
  point under gdb and started again (11 times, 2026-12-22) stalled the loop of the controller and
  the new plant for up to 7 s (4 of the 11 for more than 2 s) before it went on.
* started again, the new process takes the dead one's participant id, finds its ports "zombie"
  and replaces their segments, while the survivors keep writing into the segments it removed,
  so what they send it is lost for good (Fast DDS pull requests 4728 and 4737, issues 5053 and
  5469; not in 2.14.5). One failure of a fresh clone's ``make test`` has this shape (not caught
  in the act): the restarted plant of the reset test went 120 s without a voltage command.

:func:`use_loopback_udp` therefore gives the process, before ``rclpy.init``, the profile
``fastdds_udp_loopback.xml`` next to this module: UDPv4 bound to 127.0.0.1 with 127.0.0.1 as the
initial peer (the reach of LOCALHOST), and the discovery range ``SYSTEM_DEFAULT`` so that rmw adds
nothing to it. Processes of the default setup (``ros2 topic echo``, rviz2) still discover and talk
to ours, over UDP. The cost, measured here on 2026-12-22: the lockstep loop (plant_node and
ismc_node) ran at a median of 1528 samples/s over UDP against 1571 over shared memory (three
interleaved 10 s runs each, a loaded machine), and at 2855 against 2961 in bench/'s
``closed_loop_lockstep``, which measures both in one run (CPU per sample: plant 282 against 258 us,
controller 261 against 243 us). At 1 kHz in real time (``closed_loop_realtime --quick``, UDP and
shared memory interleaved, two 8 s runs each) UDP was no worse idle (0.64 and 0.71 % of commands
late or missing against 1.05 and 0.93 %) and worse with the recorder reading every topic (5.8 and
9.4 % against 3.9 and 5.7 %): each reader of a topic costs the writer one more UDP send.

The profile also shortens discovery. With Fast DDS's default announcements a participant that
joins a running graph was often unknown to it until a later periodic announcement, 3 s on: a
latched message from a new process reached a waiting one after 2.8-3.0 s in 5 of 8 starts
(a one-topic probe, 2026-12-23), and ``flm run --duration 1`` spent 3.6 s waiting for the
recorder's first status and 3.7-4.4 s for the rest of the rig. Twenty initial announcements
100 ms apart and one a second after that (``discovery_config``): 0 of 14 probes slow, the recorder's
status after 0.56 s, the whole rig matched 2.1-2.7 s after the launcher started (24 starts), and
a 1 s run took 5.5-6.2 s of wall time instead of 11.2-12.2 s.

A process that inherits this very profile with LOCALHOST (the nodes ``flm run`` starts: the
launcher's environment carries its own choice) gets the range too. Until 2026-12-24 it did not,
and rmw gave ``flm run``'s nodes shared memory beside UDP on every interface; with the range, a
lockstep ``flm run --duration 20`` took 10.6-12.5 s of wall time against 13.0-14.8 s (three
interleaved pairs) and the pinned realtime rig was no worse (0.8-2.2 % late + missing either way).

It changes nothing when the middleware is not Fast DDS, the range is not LOCALHOST, static peers
are set, the user names a Fast DDS profile of their own (``FASTRTPS_DEFAULT_PROFILES_FILE``,
``FASTDDS_DEFAULT_PROFILES_FILE`` or a ``DEFAULT_FASTRTPS_PROFILES.xml`` in the working folder),
or ``FLM_FASTDDS_TRANSPORT=middleware`` asks for the middleware's own setup.
"""

from __future__ import annotations

import contextlib
import os
from collections.abc import Iterator, Mapping, MutableMapping
from pathlib import Path

from flm_core.errors import FlmUsageError

__all__ = ['CHOICES', 'PROFILE', 'TRANSPORT_VAR', 'loopback_udp_changes', 'loopback_udp_scope',
           'use_loopback_udp']

#: The environment variable that chooses: ``udp_loopback`` (the default) or ``middleware``.
TRANSPORT_VAR = 'FLM_FASTDDS_TRANSPORT'
#: Its allowed values.
CHOICES = ('udp_loopback', 'middleware')
#: The Fast DDS profile given to the process.
PROFILE = Path(__file__).resolve().with_name('fastdds_udp_loopback.xml')

_FASTDDS_RMWS = ('', 'rmw_fastrtps_cpp', 'rmw_fastrtps_dynamic_cpp')
_PROFILE_VARS = ('FASTRTPS_DEFAULT_PROFILES_FILE', 'FASTDDS_DEFAULT_PROFILES_FILE')
_CWD_PROFILES = ('DEFAULT_FASTRTPS_PROFILES.xml', 'DEFAULT_FASTDDS_PROFILES.xml')


def loopback_udp_changes(environ: Mapping[str, str], cwd: str | os.PathLike = '.') -> dict[str, str]:
    """The variables to set in *environ* so that Fast DDS uses UDP on the loopback only.

    Parameters
    ----------
    environ : mapping
        The process environment (read only here).
    cwd : path-like, optional
        The working folder, where Fast DDS would load a ``DEFAULT_FASTRTPS_PROFILES.xml``.

    Returns
    -------
    dict
        Empty when the middleware's setup stays (see the module docstring for when).

    Raises
    ------
    FlmUsageError
        If ``FLM_FASTDDS_TRANSPORT`` is set to something other than :data:`CHOICES`.
    """
    choice = environ.get(TRANSPORT_VAR, '').strip() or CHOICES[0]
    if choice not in CHOICES:
        raise FlmUsageError(f'{TRANSPORT_VAR}={environ[TRANSPORT_VAR]!r} must be one of '
                            f"{', '.join(CHOICES)} (or unset for {CHOICES[0]})")
    if choice == 'middleware':
        return {}
    if environ.get('RMW_IMPLEMENTATION', '').strip() not in _FASTDDS_RMWS:
        return {}
    if environ.get('ROS_AUTOMATIC_DISCOVERY_RANGE', '').strip() != 'LOCALHOST':
        return {}
    if environ.get('ROS_STATIC_PEERS', '').strip():
        return {}
    # Our own profile inherited with LOCALHOST (a child of the launcher, whose environment carries
    # the launcher's choice) still needs the range rmw adds nothing to: else rmw adds shared memory.
    if any(environ.get(name, '').strip() not in ('', str(PROFILE)) for name in _PROFILE_VARS):
        return {}
    if any((Path(cwd) / name).is_file() for name in _CWD_PROFILES):
        return {}
    return {'FASTRTPS_DEFAULT_PROFILES_FILE': str(PROFILE),
            'ROS_AUTOMATIC_DISCOVERY_RANGE': 'SYSTEM_DEFAULT'}


def use_loopback_udp(environ: MutableMapping[str, str] | None = None) -> dict[str, str]:
    """Apply :func:`loopback_udp_changes` to *environ* (default ``os.environ``), before ``rclpy.init``.

    Returns
    -------
    dict
        What was set (empty if nothing).

    Raises
    ------
    FlmUsageError
        If ``FLM_FASTDDS_TRANSPORT`` has a value outside :data:`CHOICES`.
    """
    target = os.environ if environ is None else environ
    changes = loopback_udp_changes(target)
    target.update(changes)
    return changes


@contextlib.contextmanager
def loopback_udp_scope(discovery_range: str | None = None) -> Iterator[dict[str, str]]:
    """:func:`use_loopback_udp` on ``os.environ`` for the block (a participant made in it gets the
    nodes' setup); the variables it may change are as before afterwards.

    Parameters
    ----------
    discovery_range : str, optional
        ``ROS_AUTOMATIC_DISCOVERY_RANGE`` to set first (the launcher's monitor: ``LOCALHOST``).

    Yields
    ------
    dict
        What :func:`use_loopback_udp` set.
    """
    names = ('ROS_AUTOMATIC_DISCOVERY_RANGE', *_PROFILE_VARS)
    saved = {name: os.environ.get(name) for name in names}
    try:
        if discovery_range is not None:
            os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = discovery_range
        yield use_loopback_udp()
    finally:
        for name, value in saved.items():
            if value is None:
                os.environ.pop(name, None)
            else:
                os.environ[name] = value

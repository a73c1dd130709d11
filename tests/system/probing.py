"""What every probe of the fault suite shares: the data QoS and how /diagnostics values read back.

Two probes watch the rig: :class:`faultkit.Probe` (a node in the test's own context) and
``netns_observer.py`` (a process inside a network namespace, which cannot import ``rosutil``). This
module depends on neither, so both import it.
"""

from __future__ import annotations

from flm_ros_common.qos import qos_profile

__all__ = ['DATA_QOS', 'parse_value', 'status_values', 'status_entry']

#: The data topics' QoS (the interface contract's depth), for the probes' subscriptions.
DATA_QOS = qos_profile('data')


def parse_value(text: str):
    """A diagnostics value (always a string on the wire) back as bool, int or float when it is one."""
    if text in ('True', 'False'):
        return text == 'True'
    for kind in (int, float):
        try:
            return kind(text)
        except ValueError:
            pass
    return text


def status_values(status) -> dict:
    """``{key: parsed value}`` of one ``diagnostic_msgs/DiagnosticStatus``."""
    return {kv.key: parse_value(kv.value) for kv in status.values}


def status_entry(status, values: dict | None = None) -> dict:
    """``{'level': int, 'message': str, **values}`` of one DiagnosticStatus (*values* if parsed already)."""
    level = status.level
    level = int.from_bytes(level, 'little') if isinstance(level, bytes) else int(level)
    return {'level': level, 'message': status.message, 'hardware_id': status.hardware_id,
            **(status_values(status) if values is None else values)}

r"""Recompute a controller's reference and internals from a recorded run, checked bit for bit.

A recorded run holds, per sample, the state the controller fed back and the command it answered
with; its reference and internals (:data:`INTERNAL_NAMES`) are deterministic functions of those,
of its parameters and of its memory (the error integral, the super-twisting state). Without the
controller's ``flm/reference`` and ``flm/controller_state`` topics (the controller publishes them
only with ``publish_internals``), :func:`replay_law` runs the law again, as the controller node
did, over the answered states:

* the law is :func:`~flm_core.laws.make_controller` of the parameters in force at the first
  sample, evaluated with :meth:`~flm_core.laws.SlidingModeController.update` at
  ``t = stamp_ns * 1e-9`` (the node's own conversion);
* a later parameter snapshot stamped ``s`` (the first sim time it applies to) is applied before
  the first sample stamped at or after ``s``, by :func:`~flm_core.laws.retune_from_values`, the
  node's exact retune;
* every replayed voltage is compared with the recorded command, bit for bit. A sample that differs
  is tried once more after :meth:`~flm_core.laws.SlidingModeController.reset` (the node's
  ``~/reset`` service leaves no trace in a bag); if that matches it is counted as a reset
  (:attr:`ReplayReport.resets`), otherwise the replay stops there: the law's memory is unknown from
  that sample on, so its internals are NaN (:attr:`ReplayReport.first_unmatched`), never a guess.

The reference depends on the time and the ``reference.*`` parameters only: it is computed for
every sample whose parameters are known, also past a sample that could not be matched (it is then
not checked by a matched voltage; :meth:`ReplayReport.describe` says so).

This module has no rclpy import.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from flm_core.errors import FlmParameterError
from flm_core.laws import CONTROLLER_KINDS, LAWS, law_specs, make_controller, retune_from_values
from flm_core.references import REFERENCE_SPECS, make_reference

__all__ = ['INTERNAL_NAMES', 'ReplayReport', 'LawReplay', 'replay_law']

#: The controller's internals, in the order of its ``flm/controller_state`` message (the names
#: :data:`flm_ros_common.interface.CONTROLLER_STATE_NAMES` gives them; a test keeps both equal).
INTERNAL_NAMES = ('error', 'error_rate', 'error_integral', 'sliding', 'u_equivalent',
                  'u_switching', 'voltage')


@dataclass(frozen=True)
class ReplayReport:
    """What :func:`replay_law` could reproduce.

    Attributes
    ----------
    kind : str
        The law replayed.
    samples : int
        Answered states given (one per recorded command).
    replayed : int
        Those whose replayed voltage equals the recorded command bit for bit (their internals
        are set); all of them when :attr:`first_unmatched` is None.
    resets : int
        Controller resets inferred (a state matched only after ``reset()``).
    retunes : int
        Parameter snapshots applied during the run (those that changed a law parameter).
    first_unmatched : int or None
        Index of the first answered state that could not be matched; internals are NaN from it
        on.
    first_unmatched_stamp : int or None
        Its stamp (ns).
    reason : str
        Why (``''`` when every sample matched).
    references : int
        Answered states with a reference (the parameters were known).
    """

    kind: str
    samples: int
    replayed: int
    resets: int
    retunes: int
    first_unmatched: int | None
    first_unmatched_stamp: int | None
    reason: str
    references: int

    @property
    def exact(self) -> bool:
        """Every sample replayed bit for bit."""
        return self.first_unmatched is None and self.replayed == self.samples

    def describe(self) -> str:
        """One line: what was recomputed, or from where and why not."""
        extras = [f'{count} {name}{"s" if count != 1 else ""}' for count, name in
                  ((self.resets, 'reset'), (self.retunes, 'retune')) if count]
        extra = f" ({', '.join(extras)})" if extras else ''
        if self.exact:
            return (f'{self.kind} internals recomputed: {self.samples} answered states replayed, '
                    f'every voltage equal to the recorded command{extra}')
        at = ('' if self.first_unmatched_stamp is None else
              f' from {self.first_unmatched_stamp * 1e-9:.6g} s on (answered state '
              f'{self.first_unmatched})')
        reference = ('' if self.references == self.samples else
                     f'; reference unknown for {self.samples - self.references} samples')
        return (f'{self.kind} internals not recomputed{at}: {self.reason}; they are NaN there'
                f' ({self.replayed} of {self.samples} answered states replayed{extra}){reference}')


@dataclass
class LawReplay:
    """The recomputed topics of a run.

    Attributes
    ----------
    reference : ndarray, shape (N, 3)
        ``y_d, y_d_dot, y_d_ddot`` at each sample (NaN where the parameters are unknown).
    internals : ndarray, shape (N, 7)
        :data:`INTERNAL_NAMES` at each sample (NaN from :attr:`ReplayReport.first_unmatched`).
    report : ReplayReport
    """

    reference: np.ndarray
    internals: np.ndarray
    report: ReplayReport


def _checked(table, values: Mapping[str, object]) -> tuple[dict | None, str]:
    """``values`` of every name of ``table``, validated as the node validates them, or a reason."""
    missing = [spec.name for spec in table if spec.name not in values]
    if missing:
        shown = ', '.join(missing[:4]) + (f' and {len(missing) - 4} more' if len(missing) > 4 else '')
        return None, f'the recorded parameters lack {shown}'
    try:
        return {spec.name: spec.validate(values[spec.name]) for spec in table}, ''
    except FlmParameterError as error:
        return None, f'a recorded parameter is invalid ({error})'


def _same(voltage: float, command: float) -> bool:
    """Bit-for-bit equality of two finite floats (0.0 and -0.0 differ)."""
    return voltage == command and math.copysign(1.0, voltage) == math.copysign(1.0, command)


class _Law:
    """The law being replayed (or, when it cannot be built, only its reference)."""

    def __init__(self, kind: str, values: Mapping[str, object]) -> None:
        self.kind = kind
        self.controller = None
        self.reference = None
        self.reason = ''
        self.values: dict | None = None
        self.reference_values: dict | None = None
        if kind in LAWS:
            self.values, self.reason = _checked(law_specs(kind), values)
            if self.values is not None:
                try:
                    self.controller = make_controller(kind, self.values)
                    self.reference = self.controller.reference
                except FlmParameterError as error:
                    self.reason = f'the recorded parameters do not make a {kind} law ({error})'
        else:
            self.reason = (f'the controller {kind!r} is not one of {", ".join(CONTROLLER_KINDS)} '
                           '(a renamed node?)')
        if self.controller is None:
            self.reference_values, _ = _checked(REFERENCE_SPECS, values)
            if self.reference_values is not None:
                self.reference = make_reference(self.reference_values)

    def apply(self, values: Mapping[str, object]) -> bool:
        """Apply a later snapshot; True if it changed a parameter of the law."""
        if self.controller is not None:
            new, reason = _checked(law_specs(self.kind), values)
            if new is None:
                self.stop(f'a parameter snapshot of the run cannot be applied: {reason}',
                          reference_known=False)
                return False
            changed = [name for name, value in new.items() if self.values[name] != value]
            if changed:
                try:
                    retune_from_values(self.controller, self.kind, changed, new)
                except FlmParameterError as error:
                    self.stop(f'the controller would have refused a recorded change ({error})')
                    return False
                self.values = new
                self.reference = self.controller.reference
            return bool(changed)
        if self.reference_values is not None:
            new, _ = _checked(REFERENCE_SPECS, values)
            if new is None:
                self.reference_values = self.reference = None
                return False
            if new != self.reference_values:
                self.reference_values, self.reference = new, make_reference(new)
                return True
        return False

    def stop(self, reason: str, reference_known: bool = True) -> None:
        """No further internals: the law is not known from here on; its reference is, unless
        ``reference_known`` is false (a snapshot that could not be read).
        """
        if not reference_known:
            self.reference_values = self.reference = None
        elif self.controller is not None:
            self.reference_values = {spec.name: self.values[spec.name] for spec in REFERENCE_SPECS}
        self.controller = None
        self.reason = self.reason or reason


def _update(controller, t: float, state):
    try:
        return controller.update(t, state)
    except ValueError:
        return None


def replay_law(kind: str, stamps, states, commands,
               timeline: Sequence[tuple[int, Mapping[str, object]]]) -> LawReplay:
    """Replay a sliding-mode law over the states a controller answered (see the module docstring).

    Parameters
    ----------
    kind : str
        The law (one of :data:`~flm_core.laws.CONTROLLER_KINDS`; another name gives no internals).
    stamps : array_like of int, shape (N,)
        Stamps (ns) of the answered states, strictly increasing: one run (a plant reset, time
        going back, starts a new run, which the caller replays on its own).
    states : array_like, shape (N, 4)
        ``[theta, alpha, theta_dot, alpha_dot]`` the controller fed back at each stamp (NaN where
        the bag lacks it: no internals from that sample on).
    commands : array_like, shape (N,)
        The recorded ``flm/voltage_command`` at each stamp.
    timeline : sequence of (int, mapping)
        The controller's parameter snapshots in the order it published them: ``(stamp_ns,
        {name: value})``, every parameter of the node each. The first is in force at the first
        sample; each later one applies from the first sample stamped at or after its stamp.

    Returns
    -------
    LawReplay

    Raises
    ------
    ValueError
        If the shapes disagree, the stamps are not strictly increasing or the timeline is empty.
    """
    stamps = np.asarray(stamps, dtype=np.int64).reshape(-1)
    n = stamps.size
    states = np.asarray(states, dtype=float)
    commands = np.asarray(commands, dtype=float).reshape(-1)
    if states.shape != (n, 4) or commands.shape != (n,):
        raise ValueError(f'replay_law: {n} stamps, states of shape {states.shape} and commands of '
                         f'shape {commands.shape}; expected ({n}, 4) and ({n},)')
    if n > 1 and not np.all(stamps[1:] > stamps[:-1]):
        raise ValueError('replay_law: the stamps must be strictly increasing (one run)')
    if not timeline:
        raise ValueError('replay_law: no parameter snapshot to build the law from')
    reference = np.full((n, 3), math.nan)
    internals = np.full((n, len(INTERNAL_NAMES)), math.nan)
    law = _Law(kind, timeline[0][1])
    pending = [(int(stamp), values) for stamp, values in timeline[1:]]
    pending.reverse()  # popped from the end, in publication order
    replayed = resets = retunes = references = 0
    first_unmatched = None
    for i, (stamp, state, command) in enumerate(zip(stamps.tolist(), states.tolist(),
                                                    commands.tolist())):
        while pending and pending[-1][0] <= stamp:
            retunes += law.apply(pending.pop()[1])
        t = stamp * 1e-9
        controller = law.controller
        if controller is not None:
            output = _update(controller, t, state)
            if output is None or not _same(output.voltage, command):
                controller.reset()
                output = _update(controller, t, state)
                if output is not None and _same(output.voltage, command):
                    resets += 1
                else:
                    law.stop(_mismatch(kind, state, command, output))
                    output = None
            if output is not None:
                internals[i] = (output.error, output.error_rate, output.error_integral,
                                output.sliding, output.equivalent, output.switching,
                                output.voltage)
                reference[i] = output.reference
                replayed += 1
                references += 1
                continue
        if first_unmatched is None:
            first_unmatched = i
        if law.reference is not None:
            reference[i] = law.reference(t)
            references += 1
    report = ReplayReport(kind, n, replayed, resets, retunes, first_unmatched,
                          None if first_unmatched is None else int(stamps[first_unmatched]),
                          law.reason, references)
    return LawReplay(reference, internals, report)


def _mismatch(kind: str, state, command: float, output) -> str:
    if output is None:
        if all(math.isnan(value) for value in state):
            return 'the state the controller answered there is not in the bag'
        return f'the fed-back state {state!r} is not finite'
    return (f'the replayed {kind} voltage {output.voltage!r} V is not the recorded command '
            f'{command!r} V, nor after a reset (a parameter or a reset not in the bag?)')

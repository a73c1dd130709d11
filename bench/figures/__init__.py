"""One module per figure; each has ``NAME``, ``TITLE`` and ``measure(ctx) -> list[Row]``.

Add a figure by writing a module here and listing it in :data:`FIGURES` (in run order). ROS figures
take their domain and environment from ``ctx.ros_env()``; a figure that needs an executable we do
not ship yet returns rows with ``ours=None`` and says so in ``bound``.
"""

#: Module names under bench.figures, in the order bench/run.py runs them.
FIGURES = [
    'offline_simulation',
    'beam_simulation',
    'batch_sweep',
    'closed_loop_lockstep',
    'closed_loop_realtime',
    'per_sample_candidates',
    'per_sample_budget',
    'make_run',
    'live_view',
    'recorder',
    'analysis',
    'memory',
    'tune',
]

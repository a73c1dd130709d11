"""The Dask scale-out of ``flm tune``: a LocalCluster of 2 worker processes gives the in-process front."""

from __future__ import annotations

import json

import numpy as np
import pytest

distributed = pytest.importorskip('distributed')

from flm_core.tune import tune  # noqa: E402
from flm_core.tune_problem import InProcessEvaluator, evaluate, make_problem  # noqa: E402
from flm_tools.tune_cluster import DaskEvaluator, open_evaluator  # noqa: E402


@pytest.fixture(scope='module')
def client():
    cluster = distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                       dashboard_address=':0', silence_logs=40)
    with cluster, distributed.Client(cluster) as connected:
        yield connected


def _problem():
    # 12 runs per batch: two candidates of six draws, so a generation is several futures
    return make_problem('ismc', draws=6, seed=5, batch_runs=12,
                        settings={'duration': 0.5, 'disturbance.enabled': True})


def test_same_seed_same_front_bit_for_bit(client):
    evaluator = DaskEvaluator(client)
    assert evaluator.workers == 2
    problem = _problem()
    embedded = tune(problem, population=6, generations=3, evaluator=InProcessEvaluator())
    clustered = tune(problem, population=6, generations=3, evaluator=evaluator)
    # the whole document, to the last bit of every float (json round-trips floats exactly)
    assert json.dumps(clustered.as_dict()) == json.dumps(embedded.as_dict())
    np.testing.assert_array_equal(clustered.all_f, embedded.all_f)
    np.testing.assert_array_equal(clustered.all_x, embedded.all_x)


def test_the_batches_run_as_futures_on_the_cluster(client):
    problem = _problem()
    x = np.array([[2.0 + i, 1.0 + 0.5 * i, 0.3 + 0.05 * i] for i in range(8)])
    scored = evaluate(problem, x, DaskEvaluator(client))
    local = evaluate(problem, x)
    for name in scored.robust:
        np.testing.assert_array_equal(scored.robust[name], local.robust[name])
    executed = client.run(lambda dask_worker: dask_worker.state.executed_count)
    # (which worker took which batch is the scheduler's choice: only the total is certain)
    assert len(executed) == 2 and sum(executed.values()) >= 4, executed


def test_open_evaluator_without_options_is_in_process():
    with open_evaluator() as evaluator:
        assert isinstance(evaluator, InProcessEvaluator)
